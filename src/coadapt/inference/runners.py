"""Run NUTS or SVI on a numpyro model and return draws grouped by chain.

Both return plain dicts of numpy arrays with leading ``[chain, draw]`` axes, so the
callers can add Rao-Blackwellised draws and build one `arviz.InferenceData`.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import numpy as np
import optax
from numpyro.infer import MCMC, NUTS, SVI, Trace_ELBO, init_to_median
from numpyro.infer.autoguide import AutoNormal


class Draws(NamedTuple):
    """Posterior draws and sampler statistics.

    Attributes:
      samples: site name -> ``[chain, draw, ...]`` arrays.
      stats: statistic name -> ``[chain, draw]`` arrays (NUTS: ``diverging``, ``lp``,
        ``acceptance_rate``, ``n_steps``, ``tree_depth``, ``step_size``).
      losses: ``[steps]`` SVI loss trace (empty for NUTS).
      method: ``"nuts"`` or ``"svi"``.
    """

    samples: dict
    stats: dict
    losses: np.ndarray
    method: str


def chain_method(chains: int) -> str:
    """``"parallel"`` when there is one device per chain, else ``"vectorized"``."""
    return "parallel" if jax.local_device_count() >= chains > 1 else "vectorized"


def run_nuts(model, key, *args, chains: int = 4, draws: int = 1000, warmup: int = 1000, progress: bool = True,
             target_accept_prob: float = 0.8, dense_mass: bool = False, **kwargs) -> Draws:
    """NUTS with ``chains`` chains, in parallel across devices where there are enough.

    Example:
      >>> import jax, numpyro, numpyro.distributions as dist
      >>> def model():
      ...     numpyro.sample("x", dist.Normal())
      >>> d = run_nuts(model, jax.random.PRNGKey(0), chains=2, draws=50, warmup=50, progress=False)
      >>> d.samples["x"].shape, d.stats["diverging"].shape
      ((2, 50), (2, 50))
    """
    kernel = NUTS(model, target_accept_prob=target_accept_prob, dense_mass=dense_mass, init_strategy=init_to_median(num_samples=15))
    mcmc = MCMC(kernel, num_warmup=warmup, num_samples=draws, num_chains=chains, chain_method=chain_method(chains), progress_bar=progress)
    mcmc.run(key, *args, extra_fields=("diverging", "potential_energy", "accept_prob", "num_steps", "adapt_state.step_size"), **kwargs)
    samples = {k: np.asarray(v) for k, v in mcmc.get_samples(group_by_chain=True).items()}
    extra = mcmc.get_extra_fields(group_by_chain=True)
    num_steps = np.asarray(extra["num_steps"])
    stats = {
        "diverging": np.asarray(extra["diverging"], bool),
        "lp": -np.asarray(extra["potential_energy"], np.float64),
        "acceptance_rate": np.asarray(extra["accept_prob"], np.float64),
        "n_steps": num_steps.astype(np.int64),
        "tree_depth": np.floor(np.log2(np.maximum(num_steps, 1))).astype(np.int64) + 1,
        "step_size": np.asarray(extra["adapt_state.step_size"], np.float64),
    }
    return Draws(samples, stats, np.zeros(0), "nuts")


def run_svi(model, key, *args, steps: int = 3000, learning_rate: float = 0.05, draws: int = 4000,
            progress: bool = True, guide=None, **kwargs) -> Draws:
    """SVI with Adam under a warmup-cosine learning-rate schedule; draws from the guide.

    The guide defaults to `AutoNormal` (a diagonal normal in the unconstrained space).
    Draws come as one chain of ``draws``.

    Example:
      >>> import jax, numpyro, numpyro.distributions as dist
      >>> def model():
      ...     numpyro.sample("x", dist.Normal(3.0, 1.0))
      >>> d = run_svi(model, jax.random.PRNGKey(0), steps=500, draws=100, progress=False)
      >>> d.samples["x"].shape, d.losses.shape
      ((1, 100), (500,))
    """
    schedule = optax.warmup_cosine_decay_schedule(
        init_value=learning_rate / 10, peak_value=learning_rate, warmup_steps=max(1, steps // 20),
        decay_steps=steps, end_value=learning_rate / 100,
    )
    guide = AutoNormal(model, init_loc_fn=init_to_median(num_samples=15)) if guide is None else guide
    svi = SVI(model, guide, optax.adam(schedule), Trace_ELBO())
    key_fit, key_draw = jax.random.split(key)
    result = svi.run(key_fit, steps, *args, progress_bar=progress, **kwargs)
    post = guide.sample_posterior(key_draw, result.params, *args, sample_shape=(draws,), **kwargs)
    samples = {k: np.asarray(v)[None] for k, v in post.items()}
    return Draws(samples, {}, np.asarray(result.losses, np.float64), "svi")
