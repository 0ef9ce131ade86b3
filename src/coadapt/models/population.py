"""Distributions of adaptability across a simulated population (``--alpha-dist``)."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def parse_alpha_dist(spec: str):
    """Parse ``uniform``, ``beta:A,B``, ``fixed:V`` or ``choice:V1,V2,...``.

    Returns ``(kind, values)``; raises ``ValueError`` with the accepted forms.

    Example:
      >>> parse_alpha_dist("beta:2,5")
      ('beta', (2.0, 5.0))
    """
    forms = "uniform, beta:A,B, fixed:V, choice:V1,V2,..."
    kind, _, rest = spec.partition(":")
    try:
        values = tuple(float(v) for v in rest.split(",")) if rest else ()
    except ValueError:
        raise ValueError(f"--alpha-dist {spec!r}: numbers expected after ':' (forms: {forms})") from None
    ok = {"uniform": 0, "beta": 2, "fixed": 1}
    if kind in ok and len(values) == ok[kind]:
        pass
    elif kind == "choice" and values:
        pass
    else:
        raise ValueError(f"--alpha-dist {spec!r}: expected one of {forms}")
    if kind == "beta" and min(values) <= 0:
        raise ValueError(f"--alpha-dist {spec!r}: Beta parameters must be positive")
    if kind in ("fixed", "choice") and not all(0 <= v <= 1 for v in values):
        raise ValueError(f"--alpha-dist {spec!r}: alpha values must lie in [0, 1]")
    return kind, values


def sample_alpha(spec: str, num: int, key) -> jax.Array:
    """Draw ``num`` adaptabilities from the population ``spec`` (see `parse_alpha_dist`)."""
    kind, values = parse_alpha_dist(spec)
    if kind == "uniform":
        return jax.random.uniform(key, (num,))
    if kind == "beta":
        return jax.random.beta(key, values[0], values[1], (num,))
    if kind == "fixed":
        return jnp.full((num,), values[0])
    return jax.random.choice(key, jnp.asarray(values), (num,))
