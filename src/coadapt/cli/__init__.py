"""The ``coadapt`` command (SPEC section 5): one thin function per subcommand.

Exit codes: 0 success, 2 bad input or usage (message on stderr, nothing written),
1 internal error, 130 interrupted.
"""

from __future__ import annotations

import argparse
import os
import sys
import traceback

from coadapt.cli import fit as _fit, plan as _plan, simulate as _simulate
from coadapt.cli._common import UsageError

__all__ = ["UsageError", "build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--seed", type=int, default=0, help="random seed (every result is reproducible with it)")
    common.add_argument("--quiet", action="store_true", help="no progress on stderr")

    parser = argparse.ArgumentParser(prog="coadapt", description="Model, fit and plan against human adaptation to robots.")
    sub = parser.add_subparsers(dest="command", required=True)
    _simulate.add_parsers(sub, common)
    _fit.add_parsers(sub, common)
    _plan.add_parsers(sub, common)
    return parser


def _host_devices(count: int = 4) -> None:
    """Give JAX several host devices so NUTS chains run in parallel on CPU.

    Must run before JAX starts; a user's own ``XLA_FLAGS`` device count wins.
    """
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_force_host_platform_device_count" not in flags and "jax" not in sys.modules:
        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={count}".strip()


def main(argv=None) -> int:
    _host_devices()
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except UsageError as e:
        print(f"coadapt: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("coadapt: interrupted", file=sys.stderr)
        return 1
    except Exception:  # noqa: BLE001 - the one place that turns crashes into exit code 1
        print("coadapt: internal error", file=sys.stderr)
        traceback.print_exc()
        return 1


if __name__ == "__main__":
    sys.exit(main())
