"""Exact draws of each participant's alpha given a draw of the population parameters.

In the collapsed model NUTS samples ``(alpha_mean, alpha_concentration, eps)`` only.
Given one such draw, the participants' alphas are independent with

    p(alpha_i | n_i, a, b, eps) ∝ Beta(alpha_i; a, b) exp(n_i · log p(alpha_i, eps)),

a 1-D density that we sample by inverse CDF on the quadrature grid in
``t = asinh(logit(alpha) / pi)``: a cell is chosen with probability equal to its
trapezoid mass (or one of the closed-form end tails), and the position inside the cell
is drawn exactly from the linear interpolant of the density. This is Rao-Blackwellised
(collapsed) sampling: the joint draws are exact draws of the full posterior up to the
quadrature's discretisation.

Letters: D draws, U unique rows, P participants, Q nodes (with tails), Y grid values.
"""

from __future__ import annotations

import math
from functools import partial

import jax
import jax.numpy as jnp

from coadapt.models.bam_model import ClassLayout, Nodes, beta_params, row_log_lik


def _search(cum_flat, base, value, num_cells: int):
    """Index of the first cell whose cumulative mass exceeds ``value`` (vector binary search)."""
    lo = jnp.zeros(value.shape, jnp.int32)
    hi = jnp.full(value.shape, num_cells - 1, jnp.int32)

    def body(_, bounds):
        lo, hi = bounds
        mid = (lo + hi) // 2
        go_right = cum_flat[base + mid] <= value
        return jnp.where(go_right, mid + 1, lo), jnp.where(go_right, hi, mid)

    lo, _ = jax.lax.fori_loop(0, max(1, math.ceil(math.log2(num_cells)) + 1), body, (lo, hi))
    return jnp.minimum(lo, num_cells - 1)


def _chunk_draws(key, a, b, eps, rows, row_of_participant, layout, nodes):
    """``[Dc, P]`` alpha draws for a chunk of ``Dc`` population draws."""
    h = nodes.t[2] - nodes.t[1]
    ll = jax.vmap(lambda e: row_log_lik(nodes.alpha, e, rows, layout))(eps)  # [Dc, U, Q]
    a_, b_ = a[:, None, None], b[:, None, None]
    # interior: log density in t (Jacobian of alpha(t)); tails: closed-form masses
    log_g = ll + a_ * nodes.log_a + b_ * nodes.log_b + jnp.log(math.pi * jnp.cosh(nodes.t))
    tail_lo = ll[..., 0] + a_[..., 0] * nodes.log_a[0] - jnp.log(a_[..., 0])
    tail_hi = ll[..., -1] + b_[..., 0] * nodes.log_b[-1] - jnp.log(b_[..., 0])
    inner = log_g[..., 1:-1]
    top = jnp.maximum(jnp.max(inner, axis=-1), jnp.maximum(tail_lo, tail_hi))[..., None]
    g = jnp.exp(inner - top)
    mass = jnp.concatenate([jnp.exp(tail_lo[..., None] - top), 0.5 * h * (g[..., :-1] + g[..., 1:]),
                            jnp.exp(tail_hi[..., None] - top)], axis=-1)  # [Dc, U, Q-1]
    cum = jax.lax.associative_scan(jnp.add, mass, axis=-1)
    num_d, num_u, num_cells = cum.shape
    num_p = row_of_participant.shape[0]
    key_u = key
    base = (jnp.arange(num_d)[:, None] * num_u + row_of_participant[None, :]) * num_cells
    flat = cum.reshape(-1)
    value = jax.random.uniform(key_u, (num_d, num_p)) * flat[base + num_cells - 1]
    cell = _search(flat, base, value, num_cells)
    before = jnp.where(cell > 0, flat[base + cell - 1], 0.0)
    w = jnp.clip((value - before) / jnp.maximum(flat[base + cell] - before, 1e-30), 0.0, 1.0)
    # position inside an interior cell j (between inner nodes j-1 and j): exact for linear density
    j = jnp.clip(cell - 1, 0, inner.shape[-1] - 2)
    g_flat = g.reshape(-1)
    gbase = (jnp.arange(num_d)[:, None] * num_u + row_of_participant[None, :]) * inner.shape[-1]
    f0, f1 = g_flat[gbase + j], g_flat[gbase + j + 1]
    scale = jnp.maximum(jnp.maximum(f0, f1), 1e-30)
    f0, f1 = f0 / scale, f1 / scale  # max(f0, f1) = 1: no underflow in the squares
    den = f0 + jnp.sqrt(jnp.maximum(f0**2 + w * (f1**2 - f0**2), 0.0))
    s = jnp.where(den > 0, w * (f0 + f1) / jnp.where(den > 0, den, 1.0), 0.0)
    t = nodes.t[1 + j] + jnp.clip(s, 0.0, 1.0) * h
    alpha = jax.nn.sigmoid(math.pi * jnp.sinh(t))
    alpha = jnp.where(cell == 0, 0.0, jnp.where(cell == num_cells - 1, 1.0, alpha))
    return alpha


@partial(jax.jit, static_argnames=("layout", "chunk"))
def beta_conditional_draws(key, alpha_mean, alpha_concentration, eps, rows, row_of_participant, layout: ClassLayout, nodes: Nodes, chunk: int = 32):
    """Draw every participant's alpha given each population draw.

    Args:
      key: PRNG key.
      alpha_mean, alpha_concentration, eps: ``[D]`` population draws.
      rows: ``[U, Ga]`` unique count rows (`CountData.rows`).
      row_of_participant: int ``[P]``.
      layout, nodes: the model's class layout and quadrature nodes.
      chunk: draws processed at once (memory ``chunk * U * Q``).

    Returns:
      ``[D, P]`` alpha draws.

    Example:
      >>> import jax, jax.numpy as jnp
      >>> from coadapt.models.bam_model import class_layout, quadrature_nodes
      >>> lay = class_layout(2)
      >>> rows = jnp.array([[8.0, 2.0]])          # 8 own-mode, 2 robot-mode actions
      >>> d = beta_conditional_draws(jax.random.PRNGKey(0), jnp.full(4000, 0.5), jnp.full(4000, 2.0),
      ...                            jnp.full(4000, 0.0), rows, jnp.array([0]), lay, quadrature_nodes())
      >>> round(float(d.mean()), 2)              # Beta(1 + 2, 1 + 8) has mean 0.25
      0.25
    """
    a, b = beta_params(alpha_mean, alpha_concentration)
    eps = jnp.broadcast_to(jnp.asarray(eps, jnp.float32), a.shape)
    num = a.shape[0]
    pad = (-num) % chunk
    padded = [jnp.concatenate([v, jnp.repeat(v[-1:], pad)]) for v in (a, b, eps)]
    keys = jax.random.split(key, (num + pad) // chunk)
    blocks = [v.reshape(-1, chunk) for v in padded]
    out = jax.lax.map(
        lambda args: _chunk_draws(args[0], args[1], args[2], args[3], rows, row_of_participant, layout, nodes),
        (keys, *blocks),
    )
    return out.reshape(-1, row_of_participant.shape[0])[:num]


@partial(jax.jit, static_argnames=("layout",))
def grid_conditional_draws(key, eps, rows, row_of_participant, layout: ClassLayout, alpha_grid, log_prior):
    """Exact discrete draws of each participant's alpha on a grid given eps draws.

    Args:
      key: PRNG key.
      eps: ``[D]`` noise draws.
      rows, row_of_participant: as in `beta_conditional_draws`.
      alpha_grid: ``[Y]`` grid values; log_prior: ``[Y]`` log prior weights.

    Returns:
      ``([D, P] alpha draws, [D, U, Y] normalised log posterior of each row)``.
    """
    ll = jax.vmap(lambda e: row_log_lik(alpha_grid, e, rows, layout))(eps) + log_prior  # [D, U, Y]
    log_post = ll - jax.scipy.special.logsumexp(ll, axis=-1, keepdims=True)
    idx = jax.random.categorical(key, log_post[:, row_of_participant, :], axis=-1)  # [D, P]
    return alpha_grid[idx], log_post
