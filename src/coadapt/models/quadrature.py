"""Beta integrals over one latent in [0, 1] by tanh-sinh quadrature, and exact draws from them.

Several human models have one latent per participant on [0, 1] with a Beta population
prior: BAM's adaptability ``alpha_i``, the habit blend's ``eta_i``. The collapsed models
integrate it out,

    p(y_i | a, b, theta) = ∫ Beta(u; a, b) exp(ll_i(u, theta)) du ≈ logsumexp_j(ll_i(u_j) + w_j(a, b)),

on fixed nodes ``u_j = sigmoid(pi sinh t_j)`` (`quadrature_nodes`, weights
`beta_log_weights`), and draw ``u_i`` afterwards from ``p(u_i | y_i, a, b, theta)`` by
inverse CDF on the same nodes (`conditional_draws`). The model only supplies
``ll_i(u_j)`` at the nodes.

Letters: D draws, U rows (participants or unique count rows), P participants, Q nodes (with tails).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import betaln


class Nodes(NamedTuple):
    """Quadrature nodes for Beta integrals on [0, 1] (tanh-sinh in logit space).

    ``∫ Beta(a; A, B) f(a) da ≈ Σ_j exp(A log_a_j + B log_b_j + log_c_j
    - tail_a_j log A - tail_b_j log B - betaln(A, B)) f(a_j)``.

    Attributes:
      alpha: ``[Q]`` node values (the two tails sit at exactly 0 and 1).
      log_a: ``[Q]`` log alpha (computed from the logit: exact in float32).
      log_b: ``[Q]`` log (1 - alpha).
      log_c: ``[Q]`` log of the rest of the weight (step, Jacobian, trapezoid ends).
      tail_a, tail_b: ``[Q]`` 1 on the closed-form tail nodes at 0 and 1.
      t: ``[Q]`` the node's position on the uniform ``t`` grid (tails at the ends).
    """

    alpha: jax.Array
    log_a: jax.Array
    log_b: jax.Array
    log_c: jax.Array
    tail_a: jax.Array
    tail_b: jax.Array
    t: jax.Array


def quadrature_nodes(num_nodes: int = 128, t_max: float = 3.5) -> Nodes:
    """Nodes ``alpha = sigmoid(pi sinh t)``, ``t`` uniform on ``[-t_max, t_max]``, plus tails.

    The mass below the first node is ``∫_0^{a_lo} a^(A-1) (1-a)^(B-1) da ≈ a_lo^A / A``
    (and the mirror image at 1), with the integrand's other factor taken at 0 (at 1).

    Example:
      >>> import jax.numpy as jnp
      >>> n = quadrature_nodes()
      >>> w = beta_log_weights(n, 0.3, 2.0)      # Beta(0.3, 2) integrates to one
      >>> round(float(jnp.exp(w).sum()), 5)
      1.0
    """
    t = np.linspace(-t_max, t_max, num_nodes)
    h = t[1] - t[0]
    x = math.pi * np.sinh(t)
    log_a = -np.logaddexp(0.0, -x)
    log_b = -np.logaddexp(0.0, x)
    log_c = np.log(h) + np.log(math.pi * np.cosh(t))
    log_c[[0, -1]] += np.log(0.5)
    alpha = 1.0 / (1.0 + np.exp(-x))
    one = np.ones(1)
    return Nodes(
        alpha=jnp.asarray(np.concatenate([[0.0], alpha, [1.0]]), jnp.float32),
        log_a=jnp.asarray(np.concatenate([log_a[:1], log_a, [0.0]]), jnp.float32),
        log_b=jnp.asarray(np.concatenate([[0.0], log_b, log_b[-1:]]), jnp.float32),
        log_c=jnp.asarray(np.concatenate([[0.0], log_c, [0.0]]), jnp.float32),
        tail_a=jnp.asarray(np.concatenate([one, np.zeros(num_nodes), 0 * one]), jnp.float32),
        tail_b=jnp.asarray(np.concatenate([0 * one, np.zeros(num_nodes), one]), jnp.float32),
        t=jnp.asarray(np.concatenate([[-t_max - h], t, [t_max + h]]), jnp.float32),
    )


def beta_log_weights(nodes: Nodes, a, b):
    """``[..., Q]`` log quadrature weights of Beta(a, b) (sum to ~1)."""
    a = jnp.asarray(a)[..., None]
    b = jnp.asarray(b)[..., None]
    return (
        a * nodes.log_a
        + b * nodes.log_b
        + nodes.log_c
        - nodes.tail_a * jnp.log(a)
        - nodes.tail_b * jnp.log(b)
        - betaln(a, b)
    )


def beta_params(mean, concentration):
    """``(a, b)`` of the population Beta from its mean and concentration."""
    return mean * concentration, (1.0 - mean) * concentration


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


def conditional_draws(key, ll, a, b, row_of_participant, nodes: Nodes):
    """``[D, P]`` exact draws of ``u_i ~ Beta(u; a, b) exp(ll(u))`` on the quadrature grid.

    The density is sampled by inverse CDF in ``t = asinh(logit(u) / pi)``: a cell is chosen
    with probability equal to its trapezoid mass (or one of the closed-form end tails), and
    the position inside the cell is drawn exactly from the linear interpolant of the
    density: exact up to the quadrature's discretisation.

    Args:
      key: PRNG key.
      ll: ``[D, U, Q]`` the log-likelihood of each row at each node (``nodes.alpha``).
      a, b: ``[D]`` the Beta prior's parameters of each draw.
      row_of_participant: int ``[P]`` the row of each participant.
      nodes: `quadrature_nodes`.

    Returns:
      ``[D, P]`` draws in [0, 1].

    Example:
      >>> import jax, jax.numpy as jnp
      >>> n = quadrature_nodes()
      >>> ll = (7 * n.log_a + 3 * n.log_b)[None, None].repeat(4000, 0)   # 7 successes, 3 failures
      >>> u = conditional_draws(jax.random.PRNGKey(0), ll, jnp.ones(4000), jnp.ones(4000), jnp.array([0]), n)
      >>> abs(float(u.mean()) - 2 / 3) < 0.01                             # Beta(8, 4) has mean 2/3
      True
    """
    h = nodes.t[2] - nodes.t[1]
    a_, b_ = a[:, None, None], b[:, None, None]
    # interior: log density in t (Jacobian of u(t)); tails: closed-form masses
    log_g = ll + a_ * nodes.log_a + b_ * nodes.log_b + jnp.log(math.pi * jnp.cosh(nodes.t))
    tail_lo = ll[..., 0] + a_[..., 0] * nodes.log_a[0] - jnp.log(a_[..., 0])
    tail_hi = ll[..., -1] + b_[..., 0] * nodes.log_b[-1] - jnp.log(b_[..., 0])
    inner = log_g[..., 1:-1]
    top = jnp.maximum(jnp.max(inner, axis=-1), jnp.maximum(tail_lo, tail_hi))[..., None]
    g = jnp.exp(inner - top)
    mass = jnp.concatenate([jnp.exp(tail_lo[..., None] - top), 0.5 * h * (g[..., :-1] + g[..., 1:]),
                            jnp.exp(tail_hi[..., None] - top)], axis=-1)  # [D, U, Q-1]
    cum = jax.lax.associative_scan(jnp.add, mass, axis=-1)
    num_d, num_u, num_cells = cum.shape
    num_p = row_of_participant.shape[0]
    base = (jnp.arange(num_d)[:, None] * num_u + row_of_participant[None, :]) * num_cells
    flat = cum.reshape(-1)
    value = jax.random.uniform(key, (num_d, num_p)) * flat[base + num_cells - 1]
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
    u = jax.nn.sigmoid(math.pi * jnp.sinh(t))
    return jnp.where(cell == 0, 0.0, jnp.where(cell == num_cells - 1, 1.0, u))


def chunked_draws(key, node_log_lik, other, a, b, row_of_participant, nodes: Nodes, chunk: int = 32):
    """`conditional_draws` for ``D`` draws, a chunk at a time (memory ``chunk * U * Q``).

    Call it inside a jitted function (``node_log_lik`` is a Python function).

    Args:
      key: PRNG key.
      node_log_lik: ``other_d -> [U, Q]``: the rows' log-likelihood at the nodes given one
        draw of the model's other parameters.
      other: a pytree of ``[D, ...]`` arrays, the other parameters of each draw.
      a, b: ``[D]`` the Beta prior's parameters of each draw.
      row_of_participant: int ``[P]``.
      nodes: `quadrature_nodes`.
      chunk: draws per chunk.

    Returns:
      ``[D, P]`` draws.
    """
    num = a.shape[0]
    pad = (-num) % chunk
    grow = lambda v: jnp.concatenate([v, jnp.repeat(v[-1:], pad, axis=0)]).reshape((-1, chunk) + v.shape[1:])  # noqa: E731
    blocks = jax.tree_util.tree_map(grow, (a, b, other))
    keys = jax.random.split(key, (num + pad) // chunk)

    def one(args):
        k, (a_c, b_c, other_c) = args
        ll = jax.vmap(node_log_lik)(other_c)
        return conditional_draws(k, ll, a_c, b_c, row_of_participant, nodes)

    out = jax.lax.map(one, (keys, blocks))
    return out.reshape(-1, row_of_participant.shape[0])[:num]
