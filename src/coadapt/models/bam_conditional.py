"""Exact draws of each participant's alpha given a draw of the population parameters.

In the collapsed model NUTS samples ``(alpha_mean, alpha_concentration, eps)`` only.
Given one such draw, the participants' alphas are independent with

    p(alpha_i | n_i, a, b, eps) ∝ Beta(alpha_i; a, b) exp(n_i · log p(alpha_i, eps)),

a 1-D density that we sample by inverse CDF on the quadrature grid
(`coadapt.models.quadrature.conditional_draws`). This is Rao-Blackwellised
(collapsed) sampling: the joint draws are exact draws of the full posterior up to the
quadrature's discretisation.

Letters: D draws, U unique rows, P participants, Q nodes (with tails), Y grid values.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp

from coadapt.models.bam_model import ClassLayout, row_log_lik
from coadapt.models.quadrature import Nodes, beta_params, chunked_draws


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
    return chunked_draws(key, lambda e: row_log_lik(nodes.alpha, e, rows, layout), eps, a, b, row_of_participant, nodes,
                         chunk=chunk)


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
