"""`fit_numpyro`: fit any numpyro human model and return coadapt's InferenceData layout.

The fit hook of a user's model (see docs/custom_models.md) is usually a few lines around
this function: compute the features, call `fit_numpyro`, done.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from coadapt.inference import idata as idata_mod
from coadapt.inference.runners import run_nuts, run_svi


def fit_numpyro(model, *args, participant_ids, participant_sites=("alpha",), method: str = "nuts", chains: int = 4,
                draws: int = 1000, warmup: int = 1000, seed: int = 0, progress: bool = True, log_likelihood=None,
                attrs: dict | None = None, svi_steps: int = 3000, learning_rate: float = 0.05, **model_kwargs):
    """Run NUTS or SVI on ``model(*args, **model_kwargs)`` and build the InferenceData.

    Args:
      model: a numpyro model whose per-participant sites live in ``plate("participant", P)``.
      *args: the model's data arguments.
      participant_ids: ``[P]`` ids for the ``participant`` coordinate.
      participant_sites: sites with a trailing participant dimension.
      method, chains, draws, warmup, seed, progress, svi_steps, learning_rate: as in `fit`.
      log_likelihood: optional ``samples -> {name: [D, ...]}`` (samples flattened over
        chains); ``by_participant`` gets the ``participant`` dimension.
      attrs: attributes stored on every group (numbers and strings).

    Example:
      >>> import jax.numpy as jnp, numpy as np, numpyro, numpyro.distributions as dist
      >>> def coin(heads, flips):
      ...     with numpyro.plate("participant", heads.shape[0]):
      ...         p = numpyro.sample("alpha", dist.Beta(1.0, 1.0))
      ...     numpyro.factor("obs", jnp.sum(heads * jnp.log(p) + (flips - heads) * jnp.log1p(-p)))
      >>> post = fit_numpyro(coin, jnp.array([3.0, 9.0]), 10.0, participant_ids=np.array(["a", "b"]),
      ...                    chains=2, draws=500, warmup=300, progress=False)
      >>> [round(float(m), 1) for m in post.posterior["alpha"].mean(("chain", "draw"))]   # (h+1)/(n+2)
      [0.3, 0.8]
    """
    key = jax.random.PRNGKey(seed)
    if method == "nuts":
        out = run_nuts(model, key, *args, chains=chains, draws=draws, warmup=warmup, progress=progress, **model_kwargs)
    elif method == "svi":
        out = run_svi(model, key, *args, steps=svi_steps, learning_rate=learning_rate, draws=chains * draws,
                      progress=progress, **model_kwargs)
    else:
        raise ValueError(f"unknown method {method!r} (expected nuts or svi)")
    shape = next(iter(out.samples.values())).shape[:2]
    ll = {}
    if log_likelihood is not None:
        flat = {k: jnp.asarray(v.reshape((-1,) + v.shape[2:])) for k, v in out.samples.items()}
        ll = {k: np.asarray(v).reshape(shape + np.shape(v)[1:]) for k, v in log_likelihood(flat).items()}
    dims = {name: ["participant"] for name in participant_sites}
    info = {"method": out.method, "seed": int(seed), **(attrs or {})}
    return idata_mod.build(dict(out.samples), participant_ids=participant_ids, sample_stats=out.stats, losses=out.losses,
                           log_likelihood=ll, attrs=info, extra_dims=dims)
