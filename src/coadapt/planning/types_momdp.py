"""The type-MOMDP: the human's type hidden, the robot planning over its belief (thesis Sec. 5.5).

The observed state is the robot's decision state ``z`` (`coadapt.tasks.decisions`: in
place-and-drill the holes and the human's action of the step), the hidden value ``y`` the
person's type, static. Robot action ``r`` in ``z`` earns ``reward[y, z, r]`` (the type's
reward, learned by inverse RL or written by an expert), then the human's next action ``h``
is the branch, drawn from the type's Markov chain (`coadapt.models.types_policy.human_probs`,
the same table the simulated users of a type sample from), and ``z' = successor[z, r, h]``.
Seeing ``z'`` reveals ``h``, so the belief update is Bayes' rule on the chains' action
probabilities (thesis Eq. 5.3); there is no other observation (``O = 1``).

A new user's prior belief is the type posterior from their own demonstrations
(`coadapt.models.types_mixture.new_user_types`), or the population's type weights.

Letters: K types, Z decision states, R robot actions, H human actions, V tokens.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from coadapt.errors import InputError
from coadapt.models.types_policy import human_probs
from coadapt.planning.momdp import MOMDP, validate_momdp
from coadapt.tasks.decisions import decisions as decisions_of


def type_momdp(task, start, transition, reward, prior, *, type_labels=None) -> MOMDP:
    """The type-MOMDP of a human-first task.

    Args:
      task: a `coadapt.tasks.Task` with ``human_first`` (place-and-drill).
      start: ``[K, V]`` each type's start distribution over tokens.
      transition: ``[K, V, V]`` each type's token transitions (e.g. the posterior means of a
        ``coadapt fit types`` posterior).
      reward: ``[K, Z, R]`` each type's reward of the robot's actions (IRL's, or an expert's).
      prior: ``[K]`` the initial belief over types.
      type_labels: names of the types (default ``type0``, ...).

    Returns:
      A validated `MOMDP` with ``X = Z`` observed states, ``Y = K``, ``A = R``, ``K = H``
      branches, one observation.

    Example:
      >>> import numpy as np
      >>> from coadapt.tasks import decisions, get_task
      >>> task = get_task("place-and-drill")
      >>> d = decisions(task)
      >>> chain = np.full((2, 8, 8), 1 / 8)
      >>> m = type_momdp(task, np.full((2, 8), 1 / 8), chain, np.zeros((2, d.num_states, 4)), [0.5, 0.5])
      >>> m.num_states, m.num_actions, m.num_branches, m.num_hidden
      (109, 4, 4, 2)
    """
    d = decisions_of(task)
    probs = np.asarray(human_probs(d, start, transition), np.float64)  # [K, Z, R, H]
    num_k = probs.shape[0]
    reward = np.asarray(reward, np.float64)
    if reward.shape != (num_k, d.num_states, d.successor.shape[1]):
        raise InputError(f"type_momdp: reward must be [K, Z, R] = {(num_k, d.num_states, d.successor.shape[1])}, "
                         f"got {reward.shape}")
    prior = np.asarray(prior, np.float64)
    if prior.shape != (num_k,) or np.any(prior < 0) or not np.isclose(prior.sum(), 1.0, atol=1e-6):
        raise InputError(f"type_momdp: prior must be {num_k} probabilities summing to 1, got {prior.tolist()}")
    labels = tuple(type_labels) if type_labels is not None else tuple(f"type{k}" for k in range(num_k))
    m = MOMDP(
        successor=jnp.asarray(d.successor, jnp.int32),
        branch_prob=jnp.asarray(np.moveaxis(probs, 0, -1), jnp.float32),  # [Z, R, H, K]
        observation=jnp.ones((d.num_states, d.successor.shape[1], num_k, 1), jnp.float32),
        reward=jnp.asarray(np.moveaxis(reward, 0, -1), jnp.float32),  # [Z, R, K]
        terminal=jnp.asarray(d.terminal),
        discount=jnp.asarray(d.discount, jnp.float32),
        initial_state=jnp.asarray(d.start, jnp.int32),
        initial_belief=jnp.asarray(prior / prior.sum(), jnp.float32),
        state_labels=d.labels,
        action_labels=tuple(task.robot_actions),
        hidden_labels=labels,
        observation_labels=("none",),
    )
    validate_momdp(m)
    return m


def chains_from_posterior(idata) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Posterior means ``(start [K, V], transition [K, V, V], weights [K])`` of a types fit.

    The draws are relabelled (label switching undone by the fit), so means per type are
    meaningful.
    """
    post = idata.posterior
    if post.attrs.get("model") != "types":
        raise InputError(f"chains_from_posterior: a 'types' posterior expected, got model {post.attrs.get('model')!r}")
    mean = lambda name: post[name].mean(("chain", "draw")).values.astype(np.float64)  # noqa: E731
    return mean("start"), mean("transition"), mean("weights")
