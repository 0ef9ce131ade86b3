"""The ``coadapt`` command (SPEC section 5): one thin function per subcommand.

Exit codes: 0 success, 2 bad input or usage (one line on stderr, nothing written),
1 an internal error (one line; the traceback with ``--debug``), 130 interrupted (Ctrl-C).
"""

from __future__ import annotations

import argparse
import os
import sys
import traceback

from coadapt.cli._common import UsageError

__all__ = ["UsageError", "build_parser", "console_main", "main"]


def _global_options() -> argparse.ArgumentParser:
    """Options every subcommand takes, read before JAX starts."""
    g = argparse.ArgumentParser(add_help=False)
    g.add_argument("--seed", type=int, default=0, help="random seed (every result is reproducible with it)")
    g.add_argument("--quiet", action="store_true", help="no progress on stderr (warnings are still shown)")
    g.add_argument("--debug", action="store_true", help="show the traceback of an internal error")
    g.add_argument("--devices", type=int, default=None,
                   help="host devices for JAX on CPU, e.g. one per NUTS chain (default 4; set before JAX starts)")
    g.add_argument("--no-cache", action="store_true",
                   help="do not use the persistent compilation cache (COADAPT_CACHE_DIR=off does the same)")
    return g


def build_parser() -> argparse.ArgumentParser:
    """The full parser (imports the model registry for ``coadapt fit <model>``)."""
    from coadapt import __version__
    from coadapt.cli import fit as _fit, plan as _plan, simulate as _simulate

    common = _global_options()
    parser = argparse.ArgumentParser(prog="coadapt", description="Model, fit and plan against human adaptation to robots.")
    parser.add_argument("--version", action="version", version=f"coadapt {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _simulate.add_parsers(sub, common)
    _fit.add_parsers(sub, common)
    _plan.add_parsers(sub, common)
    from coadapt.cli import importer as _importer
    _importer.add_parsers(sub, common)
    from coadapt.cli import study as _study
    _study.add_parsers(sub, common)
    return parser


def _host_devices(count: int | None) -> None:
    """Give JAX ``count`` host devices (NUTS chains run in parallel on CPU).

    Must run before JAX starts its backend; a user's own ``XLA_FLAGS`` device count wins
    unless ``--devices`` is given.
    """
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_force_host_platform_device_count" in flags:
        if count is None:
            return
        flags = " ".join(f for f in flags.split() if "xla_force_host_platform_device_count" not in f)
    os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={count or 4}".strip()


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    early, _ = _global_options().parse_known_args(argv)
    debug = early.debug
    try:
        if early.devices is not None and early.devices < 1:
            raise UsageError(f"--devices {early.devices}: at least 1")
        _host_devices(early.devices)
        if os.environ.get("COADAPT_DISTRIBUTED", "") not in ("", "0"):
            import jax  # every host runs this command; JAX finds the others (docs/scale.md)

            jax.distributed.initialize()
        args = build_parser().parse_args(argv)
        if not args.no_cache:
            from coadapt.cache import enable_compilation_cache

            enable_compilation_cache()
        return args.func(args)
    except UsageError as e:
        print(f"coadapt: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("coadapt: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # the reader stopped reading (`coadapt summary post.nc | head`)
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0
    except Exception as e:  # noqa: BLE001 - the one place that turns errors into exit codes
        from coadapt.errors import InputError

        if isinstance(e, InputError):
            print(f"coadapt: {e}", file=sys.stderr)
            return 2
        if debug:
            traceback.print_exc()
        print(f"coadapt: internal error: {type(e).__name__}: {e}"
              + ("" if debug else " (run again with --debug for the traceback; please report it)"), file=sys.stderr)
        return 1


def console_main() -> int:
    """The ``coadapt`` console script: `main` under a fixed ``PYTHONHASHSEED``.

    Some compiled programs (numpyro's ELBO sums its sites in ``set`` order) differ with
    Python's per-process string-hash seed, so the persistent compilation cache would miss
    them in every new process. A fixed seed makes them identical; it must be set before the
    interpreter starts, hence one re-exec (tens of milliseconds) when it is not set.
    """
    if os.environ.get("PYTHONHASHSEED") is None:
        env = {**os.environ, "PYTHONHASHSEED": "0"}
        try:
            os.execve(sys.executable, [sys.executable, "-m", "coadapt.cli", *sys.argv[1:]], env)
        except OSError:
            pass  # cannot re-exec: run as we are, the cache just misses those programs
    return main()


if __name__ == "__main__":
    sys.exit(main())
