"""Posterior predictive draws: the logged states replayed through BAM's `action_probs`."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import xarray as xr

from coadapt.models import bam


def posterior_predictive(idata, sessions, task, *, num_draws: int = 200, seed: int = 0, preferred_mode=None):
    """Replicated human actions at every logged step, one set per posterior draw.

    The features (``act(m_h)``, ``act(m_r)``) are those of the logged history, as BAM
    conditions on it; each replicated action is drawn from
    ``action_probs(alpha_i, eps, act(m_h), act(m_r))`` at a posterior draw of
    ``(alpha_i, eps)``. Draws are thinned evenly to about ``num_draws`` in all.

    Returns:
      A copy of ``idata`` with a ``posterior_predictive`` group: ``human_action``
      (chain, draw, step), ``step`` as in ``log_likelihood``, and ``agree_robot_share``
      (chain, draw, participant): the share of disagreement steps on which the replicated
      person took the robot's action (NaN with none), a check statistic for alpha.

    Example:
      >>> import jax
      >>> from coadapt.tasks import table_carrying, simulate
      >>> from coadapt.robots import fixed_robot
      >>> from coadapt.inference import fit
      >>> task = table_carrying()
      >>> logs, _ = simulate(task, fixed_robot(task), bam.human_policy(task, 3), bam.Params.create([0.3, 0.7]), jax.random.PRNGKey(0), 2)
      >>> post = fit(logs, task, alpha_prior="grid", eps=0.05, progress=False)
      >>> posterior_predictive(post, logs, task, num_draws=40).posterior_predictive["human_action"].shape[:2]
      (4, 10)
    """
    k = int(idata.posterior.attrs.get("k", 3))
    feats = bam.features(sessions, task, k=k, preferred_mode=preferred_mode)
    post = idata.posterior
    chains, draws = post.sizes["chain"], post.sizes["draw"]
    keep = np.unique(np.linspace(0, draws - 1, max(1, num_draws // chains)).astype(int))
    alpha = np.asarray(post["alpha"].values[:, keep], np.float32).reshape(-1, feats.num_participants)
    if "eps" in post:
        eps = np.asarray(post["eps"].values[:, keep], np.float32).reshape(-1)
    else:
        eps = np.full(alpha.shape[0], float(post.attrs["eps_fixed"]), np.float32)
    mask = np.asarray(feats.mask)
    step_index = jnp.asarray(np.flatnonzero(mask.reshape(-1)))
    keys = jax.random.split(jax.random.PRNGKey(seed), alpha.shape[0])

    def one(args):
        key, a, e = args
        a_s = a[feats.participant][:, None]
        probs = bam.action_probs(a_s, e, feats.human_mode_action, feats.robot_mode_action, feats.num_actions)
        act = jax.random.categorical(key, jnp.log(probs), axis=-1)
        dis = (feats.human_mode_action != feats.robot_mode_action) & feats.mask
        agree = jax.ops.segment_sum(((act == feats.robot_mode_action) & dis).sum(1), feats.participant, feats.num_participants)
        total = jax.ops.segment_sum(dis.sum(1), feats.participant, feats.num_participants)
        return act.reshape(-1)[step_index], jnp.where(total > 0, agree / jnp.maximum(total, 1), jnp.nan)

    acts, share = jax.lax.map(one, (keys, jnp.asarray(alpha), jnp.asarray(eps)), batch_size=32)
    shape = (chains, len(keep))
    ds = xr.Dataset(
        {
            "human_action": (("chain", "draw", "step"), np.asarray(acts).reshape(shape + (-1,))),
            "agree_robot_share": (("chain", "draw", "participant"), np.asarray(share).reshape(shape + (-1,))),
        },
        coords={"chain": np.arange(chains), "draw": keep, "participant": post["participant"].values},
        attrs=dict(post.attrs),
    )
    out = idata.copy()
    out.add_groups(posterior_predictive=ds)
    return out


def simulate_predictive(idata, task, robot, *, num_draws: int = 20, num_sessions: int = 3, max_steps: int | None = None,
                        seed: int = 0, preferred_mode=None):
    """Fresh sessions simulated with BAM for posterior draws of every participant.

    Each of ``num_draws`` posterior draws (thinned evenly) plays every participant, with
    their ``(alpha_i, eps)`` of that draw, against ``robot`` for ``num_sessions``
    sessions (``k`` from the fit's attrs).

    Returns:
      `xarray.Dataset` with ``final_state`` (draw, participant, session) and
      ``discounted_return`` (draw, participant, session).

    Example:
      >>> import jax
      >>> from coadapt.tasks import table_carrying, simulate
      >>> from coadapt.robots import fixed_robot
      >>> from coadapt.inference import fit
      >>> task = table_carrying()
      >>> logs, _ = simulate(task, fixed_robot(task), bam.human_policy(task, 3), bam.Params.create([0.3, 0.7]), jax.random.PRNGKey(0), 2)
      >>> post = fit(logs, task, alpha_prior="grid", eps=0.05, progress=False)
      >>> simulate_predictive(post, task, fixed_robot(task), num_draws=5)["final_state"].shape
      (5, 2, 3)
    """
    from coadapt.tasks.simulate import simulate

    post = idata.posterior
    k = int(post.attrs.get("k", 3))
    alpha = np.asarray(post["alpha"].values, np.float32).reshape(-1, post.sizes["participant"])
    eps = (np.asarray(post["eps"].values, np.float32).reshape(-1) if "eps" in post
           else np.full(alpha.shape[0], float(post.attrs["eps_fixed"]), np.float32))
    keep = np.unique(np.linspace(0, alpha.shape[0] - 1, num_draws).astype(int))
    a, e = alpha[keep], np.broadcast_to(eps[keep, None], alpha[keep].shape)
    pref = task.preferred_mode if preferred_mode is None else preferred_mode
    params = bam.Params.create(a.reshape(-1), e.reshape(-1), pref)
    _, out = simulate(task, robot, bam.human_policy(task, k), params, jax.random.PRNGKey(seed), num_sessions, max_steps)
    shape = a.shape + (num_sessions,)
    dims = ("draw", "participant", "session")
    return xr.Dataset(
        {"final_state": (dims, np.asarray(out.final_state).reshape(shape)),
         "discounted_return": (dims, np.asarray(out.discounted_return).reshape(shape))},
        coords={"draw": keep, "participant": post["participant"].values, "session": np.arange(num_sessions)},
    )
