"""`fit`: the one fit pipeline behind every registered human model and ``coadapt fit <model>``.

    logs ─► model.features ─► model.check ─► NUTS / SVI on model.numpyro_model (compiled once,
    reused) ─► model.complete (e.g. Rao-Blackwellised draws) ─► model.log_likelihood (per
    participant, the LOO unit) [+ model.step_log_likelihood] ─► prior draws ─► InferenceData
    ─► convergence checks (a `ConvergenceWarning` naming the worst parameters)

A model with no latent site left to sample (BAM on the grid with eps fixed) is computed
exactly: its draws come from the ``complete`` hook alone (method ``"exact"``).
"""

from __future__ import annotations

import warnings

import jax
import numpy as np

from coadapt.errors import ConvergenceWarning, InputError
from coadapt.inference import idata as idata_mod
from coadapt.inference.runners import Draws, latent_site_names, run_nuts, run_svi
from coadapt.pytrees import join_static, split_static
from coadapt.inference.summary import convergence, summary
from coadapt.models.registry import get_model

METHODS = ("nuts", "svi")
MCMC_ONLY = ("chains", "warmup", "target_accept_prob")
SVI_ONLY = ("svi_steps", "learning_rate")
STEP_LOG_LIKELIHOOD_LIMIT = 5e7  # values; "auto" skips the per-step group above this
DEFAULTS = {"chains": 4, "warmup": 1000, "target_accept_prob": 0.8, "svi_steps": 3000, "learning_rate": 0.05}


def _positive_int(name, value):
    if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < 1:
        raise InputError(f"{name}={value!r}: a positive integer expected")
    return int(value)


def settings(method: str = "nuts", *, chains=None, draws=None, warmup=None, target_accept_prob=None, svi_steps=None,
             learning_rate=None, spell=None) -> dict:
    """The sampler settings, checked: MCMC-only options are refused for SVI and the reverse.

    ``draws`` is the number of posterior draws per chain for NUTS (default 1000) and the
    number of draws from the fitted guide for SVI (default 4000). ``spell`` maps option names
    to the caller's spelling in messages (the command line's ``--svi-steps``).

    Example:
      >>> settings("svi", draws=1000)["draws"]
      1000
    """
    if method not in METHODS:
        raise InputError(f"method={method!r}: expected one of {', '.join(METHODS)}")
    given = {"chains": chains, "warmup": warmup, "target_accept_prob": target_accept_prob, "svi_steps": svi_steps,
             "learning_rate": learning_rate}
    spell = spell or {}
    wrong = [spell.get(name, name) for name in (MCMC_ONLY if method == "svi" else SVI_ONLY) if given[name] is not None]
    if wrong:
        raise InputError(f"{', '.join(wrong)}: {'MCMC' if method == 'svi' else 'SVI'}-only option(s), "
                         f"not used by method={method!r}")
    out = {name: DEFAULTS[name] if value is None else value for name, value in given.items()
           if name not in (MCMC_ONLY if method == "svi" else SVI_ONLY)}
    out["draws"] = (4000 if method == "svi" else 1000) if draws is None else draws
    for name in ("chains", "draws", "svi_steps"):
        if name in out:
            out[name] = _positive_int(name, out[name])
    if "warmup" in out and (not isinstance(out["warmup"], (int, np.integer)) or out["warmup"] < 0):
        raise InputError(f"warmup={out['warmup']!r}: a non-negative integer expected")
    if "target_accept_prob" in out and not 0 < out["target_accept_prob"] < 1:
        raise InputError(f"target_accept_prob={out['target_accept_prob']!r}: must lie in (0, 1)")
    if "learning_rate" in out and not out["learning_rate"] > 0:
        raise InputError(f"learning_rate={out['learning_rate']!r}: must be positive")
    out["method"] = method
    return out


def fit(sessions, task, model: str = "bam", *, method: str = "nuts", chains=None, draws=None, warmup=None,
        target_accept_prob=None, svi_steps=None, learning_rate=None, seed: int = 0, progress: bool = True,
        step_log_likelihood="auto", prior_draws: int = 1000, **options):
    """Fit the human model registered as ``model`` to ``sessions`` of ``task``.

    Args:
      sessions: `coadapt.logs.Sessions`.
      task: the `Task` the logs are of.
      model: a registered name (`coadapt.models.model_names`).
      method: ``"nuts"`` or ``"svi"``; chains, draws, warmup, target_accept_prob,
        svi_steps, learning_rate: see `settings` (MCMC-only and SVI-only options are refused
        for the other method).
      seed: the one seed every random step derives from.
      progress: one progress bar (plain lines when stderr is not a terminal).
      step_log_likelihood: also store the per-step log-likelihood (``True``, ``False``, or
        ``"auto"``: unless it would exceed 5e7 values).
      prior_draws: draws in the ``prior`` group (0: none).
      **options: the model's options (`HumanModel.options`; BAM: ``k``, ``alpha_prior``,
        ``alpha_grid``, ``eps``, ``collapse``, ``num_nodes``, ``preferred_mode``).

    Returns:
      `arviz.InferenceData` in the layout of `coadapt.inference.idata`. A fit whose
      diagnostics fail (R-hat > 1.01, ESS < 400, divergences; for SVI an ELBO still moving)
      warns with `coadapt.errors.ConvergenceWarning`; ``idata.posterior.attrs["converged"]``
      says the same.

    Raises:
      TypeError: an option the model does not have (the message lists its options).
      coadapt.errors.InputError: a bad option value, or logs the model cannot explain
        (e.g. an action of probability zero under every parameter value, naming session and step).

    Example:
      >>> import jax
      >>> from coadapt.tasks import table_carrying, simulate
      >>> from coadapt.robots import fixed_robot
      >>> from coadapt.models import bam
      >>> task = table_carrying()
      >>> params = bam.Params.create(alpha=[0.2, 0.8], eps=0.05)
      >>> logs, _ = simulate(task, fixed_robot(task), bam.human_policy(task, 3), params, jax.random.PRNGKey(0), 2)
      >>> post = fit(logs, task, alpha_prior="grid", eps=0.05, progress=False)
      >>> post.posterior["alpha"].shape, post.posterior.attrs["method"]
      ((4, 1000, 2), 'exact')
    """
    spec = get_model(model)
    run = settings(method, chains=chains, draws=draws, warmup=warmup, target_accept_prob=target_accept_prob,
                   svi_steps=svi_steps, learning_rate=learning_rate)
    if step_log_likelihood not in (True, False, "auto"):
        raise InputError(f"step_log_likelihood={step_log_likelihood!r}: expected True, False or 'auto'")
    opts = spec.resolve(options)
    data = spec.features(sessions, task, **opts)
    if spec.check is not None:
        spec.check(data, sessions, **opts)
    key_fit, key_complete, key_prior = jax.random.split(jax.random.PRNGKey(seed), 3)

    draws_ = _sample(spec, data, opts, run, key_fit, progress)
    chains_, per_chain = next(iter(draws_.stats.values())).shape[:2] if draws_.stats else (1, run["draws"])
    if draws_.method == "exact":
        chains_, per_chain = run.get("chains", 1), run["draws"]
    num = chains_ * per_chain
    flat = {name: jax.numpy.asarray(v.reshape((num,) + v.shape[2:])) for name, v in draws_.samples.items()}
    if spec.complete is not None:
        flat = spec.complete(key_complete, data, flat, num, **opts)
    shape = (chains_, per_chain)
    posterior = {name: np.asarray(v).reshape(shape + np.shape(v)[1:]) for name, v in flat.items()}
    for name, v in posterior.items():
        if not np.isfinite(v).all():
            raise RuntimeError(f"internal error: non-finite draws of {name!r}; please report with the seed and data")

    ll = np.asarray(spec.log_likelihood(data, flat, **opts)).reshape(shape + (-1,))
    if not np.isfinite(ll).all():
        raise RuntimeError("internal error: a non-finite participant log-likelihood; please report with the seed and data")
    steps_ll = None
    if spec.step_log_likelihood is not None and step_log_likelihood is not False:
        num_steps = int(np.asarray(sessions.mask).sum())
        if step_log_likelihood is True or num * num_steps <= STEP_LOG_LIKELIHOOD_LIMIT:
            steps_ll = np.asarray(spec.step_log_likelihood(data, flat, **opts)).reshape(shape + (-1,))

    prior = _prior(spec, data, opts, key_prior, prior_draws, set(posterior)) if prior_draws else None
    described = spec.describe(data, sessions, task, **opts) if spec.describe is not None else {}
    attrs = {"model": spec.name, "method": draws_.method, "seed": int(seed),
             "draws_meaning": {"nuts": "MCMC draws per chain", "svi": "independent draws from the fitted guide",
                               "exact": "independent draws from the exact posterior"}[draws_.method],
             **described.get("attrs", {})}
    if draws_.method == "nuts":
        attrs.update(warmup=int(run["warmup"]), target_accept_prob=float(run["target_accept_prob"]))
    if draws_.method == "svi":
        attrs.update(svi_steps=int(run["svi_steps"]), learning_rate=float(run["learning_rate"]))
    idata = idata_mod.build(
        posterior, participant_ids=sessions.participant_ids, participant_sites=spec.participant_sites, prior=prior,
        obs_name=spec.observation,
        sample_stats={k: v.reshape(shape) for k, v in draws_.stats.items()}, log_likelihood=ll,
        log_likelihood_steps=steps_ll, observed=described.get("observed"), constant=described.get("constant"),
        coords=described.get("coords"), dims=described.get("dims"), losses=draws_.losses, attrs=attrs,
    )
    report = convergence(idata, summary(idata) if draws_.method == "nuts" else None)
    idata_mod.set_attrs(idata, converged=report["converged"])
    if not report["converged"]:
        warnings.warn(f"fit diagnostics: {spec.name} by {draws_.method} did not converge: " + "; ".join(report["problems"]),
                      ConvergenceWarning, stacklevel=2)
    return idata


def _sample(spec, data, opts, run, key, progress):
    """Run the sampler on the model's latent sites (none left: the "exact" path)."""
    arrays, static = split_static(data)
    model = spec.numpyro_model
    model_opts = spec.model_options(opts)
    if not latent_site_names(lambda a: model(join_static(a, static), **model_opts), arrays):
        return Draws({}, {}, np.zeros(0), "exact")
    label = f"{spec.name} {run['method']}"
    init = None
    if spec.init is not None:  # the model's own starting points, seeded from the fit's key
        init_seed = int(jax.random.randint(jax.random.fold_in(key, 1), (), 0, 2**31 - 1))
        init = spec.init(init_seed, data, run.get("chains", 1), **opts)
    if run["method"] == "nuts":
        return run_nuts(model, key, data, options=model_opts, chains=run["chains"], draws=run["draws"], warmup=run["warmup"],
                        progress=progress, target_accept_prob=run["target_accept_prob"], label=label, init_params=init)
    return run_svi(model, key, data, options=model_opts, steps=run["svi_steps"], learning_rate=run["learning_rate"],
                   draws=run["draws"], progress=progress, label=label,
                   init_params=None if init is None else {k: v[0] for k, v in init.items()})


def _prior(spec, data, opts, key, num, names):
    if spec.prior is not None:
        draws = spec.prior(key, data, num, **opts)
    else:
        from numpyro.infer import Predictive

        draws = Predictive(spec.numpyro_model, num_samples=num)(key, data, **spec.model_options(opts))
    return {name: np.asarray(v)[None] for name, v in draws.items() if name in names}
