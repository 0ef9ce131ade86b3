"""`fit`: the one fit pipeline behind every registered human model and ``coadapt fit <model>``.

    logs ─► model.features ─► model.check ─► NUTS / SVI on model.numpyro_model (compiled once,
    reused) ─► model.complete (e.g. Rao-Blackwellised draws) ─► model.log_likelihood (per
    participant, the LOO unit) [+ model.step_log_likelihood] ─► prior draws ─► InferenceData
    ─► convergence checks (a `ConvergenceWarning` naming the worst parameters)

A model with no latent site left to sample (BAM on the grid with eps fixed) is computed
exactly: its draws come from the ``complete`` hook alone (method ``"exact"``).
"""

from __future__ import annotations

import sys
import time
import warnings

import arviz as az
import jax
import numpy as np

from coadapt._atomic import atomic_path

from coadapt.errors import ConvergenceWarning, InputError
from coadapt.inference import idata as idata_mod
from coadapt.inference import output
from coadapt.inference import shard as shard_mod
from coadapt.inference.runners import PRECISIONS, Draws, Progress, latent_site_names, run_nuts, run_svi
from coadapt.pytrees import join_static, split_static
from coadapt.inference.summary import convergence, remember, summary
from coadapt.models.registry import STEP_LABELS_MAX, get_model

METHODS = ("nuts", "svi")
MCMC_ONLY = ("chains", "warmup", "target_accept_prob", "precision")
SVI_ONLY = ("svi_steps", "learning_rate")
DEFAULTS = {"chains": 4, "warmup": 1000, "target_accept_prob": 0.8, "precision": "auto", "svi_steps": 3000,
            "learning_rate": 0.05}


def _positive_int(name, value):
    if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < 1:
        raise InputError(f"{name}={value!r}: a positive integer expected")
    return int(value)


def settings(method: str = "nuts", *, chains=None, draws=None, warmup=None, target_accept_prob=None, precision=None,
             svi_steps=None, learning_rate=None, spell=None) -> dict:
    """The sampler settings, checked: MCMC-only options are refused for SVI and the reverse.

    ``draws`` is the number of posterior draws per chain for NUTS (default 1000) and the
    number of draws from the fitted guide for SVI (default 4000). ``precision`` is NUTS'
    floating type (`coadapt.inference.runners.run_nuts`: ``"auto"``, the default, samples in
    float64 when the log density is too large for float32 rounding). ``spell`` maps option names
    to the caller's spelling in messages (the command line's ``--svi-steps``).

    Example:
      >>> settings("svi", draws=1000)["draws"]
      1000
    """
    if method not in METHODS:
        raise InputError(f"method={method!r}: expected one of {', '.join(METHODS)}")
    given = {"chains": chains, "warmup": warmup, "target_accept_prob": target_accept_prob, "precision": precision,
             "svi_steps": svi_steps, "learning_rate": learning_rate}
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
    if "precision" in out and out["precision"] not in PRECISIONS:
        raise InputError(f"precision={out['precision']!r}: expected one of {', '.join(PRECISIONS)}")
    if "learning_rate" in out and not out["learning_rate"] > 0:
        raise InputError(f"learning_rate={out['learning_rate']!r}: must be positive")
    out["method"] = method
    return out


def fit(sessions, task, model: str = "bam", *, method: str = "nuts", chains=None, draws=None, warmup=None,
        target_accept_prob=None, precision=None, svi_steps=None, learning_rate=None, seed: int = 0, progress: bool = True,
        step_log_likelihood="auto", prior_draws="auto", thin="auto", out=None, memory_limit=None, spell=None,
        shard: bool = False, **options):
    """Fit the human model registered as ``model`` to ``sessions`` of ``task``.

    Args:
      sessions: `coadapt.logs.Sessions`.
      task: the `Task` the logs are of.
      model: a registered name (`coadapt.models.model_names`).
      method: ``"nuts"`` or ``"svi"``; chains, draws, warmup, target_accept_prob,
        precision, svi_steps, learning_rate: see `settings` (MCMC-only and SVI-only options are refused
        for the other method).
      seed: the one seed every random step derives from.
      progress: one progress bar (plain lines when stderr is not a terminal), and the
        output plan (`coadapt.inference.output.format_plan`) before sampling.
      step_log_likelihood: also store the per-step log-likelihood (``True``, ``False``, or
        ``"auto"``: unless it would exceed 5e7 values).
      prior_draws: draws in the ``prior`` group (0: none; ``"auto"``: 1000, fewer past
        20,000 participants).
      thin: keep every ``thin``-th draw of each chain (``"auto"``: all, unless a
        participant-indexed variable would pass 2e8 values; see `coadapt.inference.output`).
      out: a ``.nc`` path: write the InferenceData there (atomically), the participant groups
        a block of draws at a time so that memory does not grow with them, and return it
        opened lazily from the file.
      memory_limit: bytes the fit may use (default: the memory available now); a fit whose
        planned output cannot fit is refused before sampling (`output.OutputTooLarge`).
      spell: the caller's spelling of the output options in that refusal (the command line's
        ``--thin``).
      shard: split the model's count rows over every JAX device (`coadapt.inference.shard`;
        all hosts' devices after ``jax.distributed.initialize()``); the chains then run
        vectorised on the mesh. BAM and habit split their features (the hooks run sharded
        too); types splits the sampler's per-participant counts, padded with zero-count
        participants (`coadapt.models.registry.HumanModel.shard_pad`).
      **options: the model's options (`HumanModel.options`; BAM: ``k``, ``alpha_prior``,
        ``alpha_grid``, ``eps``, ``collapse``, ``num_nodes``, ``preferred_mode``).

    Returns:
      `arviz.InferenceData` in the layout of `coadapt.inference.idata`. A fit whose
      diagnostics fail (R-hat > 1.01, ESS < 400, divergences; for SVI an ELBO still moving)
      warns with `coadapt.errors.ConvergenceWarning`; ``idata.posterior.attrs["converged"]``
      says the same.

    Raises:
      TypeError: an option the model does not have (the message lists its options).
      coadapt.errors.InputError: a bad option value, an output too large for the memory, or
        logs the model cannot explain (e.g. an action of probability zero under every
        parameter value, naming session and step).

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
                   precision=precision, svi_steps=svi_steps, learning_rate=learning_rate)
    opts = spec.resolve(options)
    if out is not None and not str(out).endswith(".nc"):
        raise InputError(f"out={str(out)!r}: the posterior is written as netCDF, use a .nc name")
    plan = output.plan_output(
        participants=sessions.num_participants, steps=int(np.asarray(sessions.mask).sum()),
        chains=run.get("chains", 1), draws=run["draws"], participant_variables=_participant_variables(spec, opts),
        thin=thin, prior_draws=prior_draws, step_log_likelihood=step_log_likelihood,
        has_step_log_likelihood=spec.step_log_likelihood is not None, streamed=out is not None, memory_limit=memory_limit)
    output.check_plan(plan, spell)
    if progress:
        print(output.format_plan(plan), file=sys.stderr, flush=True)
    data = spec.features(sessions, task, **opts)
    if spec.check is not None:
        spec.check(data, sessions, **opts)
    described_from, sampled = data, None
    if shard:
        data, sampled = _shard(spec, data, opts)
    key_fit, key_complete, key_prior = jax.random.split(jax.random.PRNGKey(seed), 3)

    draws_ = _sample(spec, data, opts, run, key_fit, progress, sampled)
    chains_, per_chain = next(iter(draws_.stats.values())).shape[:2] if draws_.stats else (1, run["draws"])
    if draws_.method == "exact":
        chains_, per_chain = run.get("chains", 1), run["draws"]
    step = plan.thin
    kept = -(-per_chain // step)
    samples = {k: v[:, ::step] for k, v in draws_.samples.items()}
    stats = {k: v.reshape((chains_, per_chain))[:, ::step] for k, v in draws_.stats.items()}
    num = chains_ * kept
    flat = {name: jax.numpy.asarray(v.reshape((num,) + v.shape[2:])) for name, v in samples.items()}
    described = spec.describe(described_from, sessions, task, **opts) if spec.describe is not None else {}
    steps_labels = (described.get("coords") or {}).get("step")
    if steps_labels is not None and len(steps_labels) > STEP_LABELS_MAX:  # numbered (`step_labels`), and said so
        described = {**described, "coords": {**described["coords"], "step": np.arange(len(steps_labels))},
                     "attrs": {**described.get("attrs", {}), "step_coordinate": "positions; see step_session, step_t"}}
    dims = described.get("dims") or {}
    big = lambda name: name in spec.participant_sites or "participant" in dims.get(name, ())  # noqa: E731
    attrs = {"model": spec.name, "method": draws_.method, "seed": int(seed),
             "draws_meaning": {"nuts": "MCMC draws per chain", "svi": "independent draws from the fitted guide",
                               "exact": "independent draws from the exact posterior"}[draws_.method],
             **described.get("attrs", {})}
    if draws_.method == "nuts":
        attrs.update(warmup=int(run["warmup"]), target_accept_prob=float(run["target_accept_prob"]),
                     sampler_precision=draws_.precision)
    if draws_.method == "svi":
        attrs.update(svi_steps=int(run["svi_steps"]), learning_rate=float(run["learning_rate"]))
    if step > 1:
        attrs.update(thin=int(step), draws_sampled=int(per_chain))
    prior = _prior(spec, described_from, opts, key_prior, plan.prior_draws, None) if plan.prior_draws else None
    shape = (chains_, kept)
    parts = dict(spec=spec, data=data, opts=opts, flat=flat, num=num, kept=kept, key=key_complete, block=plan.block,
                 steps=plan.step_log_likelihood, big=big, progress=progress)
    if out is None:
        store = output.MemoryStore(shape)
        _participant_groups(store=store, **parts)
        prior = {k: v for k, v in (prior or {}).items() if k in store.arrays} or None
        idata = idata_mod.build(
            store.arrays, participant_ids=sessions.participant_ids, participant_sites=spec.participant_sites, prior=prior,
            obs_name=spec.observation, sample_stats=stats, log_likelihood=store.ll, log_likelihood_steps=store.steps_ll,
            observed=described.get("observed"), constant=described.get("constant"), coords=described.get("coords"),
            dims=described.get("dims"), losses=draws_.losses, attrs=attrs)
        return _checked(idata, spec, draws_.method, progress)
    with atomic_path(out) as tmp:
        writer = output.NetcdfWriter(tmp)
        store = output.FileStore(writer, shape, sessions.participant_ids, described, spec, attrs)
        _participant_groups(store=store, **parts)
        store.finish(prior, stats, draws_.losses)
        lazy = _checkable(tmp)
        report = _report(lazy, spec, draws_.method, progress)
        table = summary(lazy) if draws_.method == "nuts" else None  # remembered: not computed again
        _close(lazy)
        writer.set_attrs(idata_mod.clean_attrs({"converged": report["converged"]}))
        writer.close_file()
    written = az.from_netcdf(out)
    if table is not None:
        remember(written, table)
    return written


def _participant_variables(spec, opts) -> int:
    return int(spec.participant_values(opts)) if spec.participant_values is not None else max(1, len(spec.participant_sites))


def _participant_groups(*, store, spec, data, opts, flat, num, kept, key, block, steps, big, progress):
    """The model's ``complete`` and log-likelihood hooks a block of draws at a time, each block stored at once."""
    ranges = output.blocks(num, block)
    bar = Progress(f"{spec.name} participant draws and log-likelihood", num, progress and len(ranges) > 1)

    def compute(b):  # dispatched, not waited for: JAX computes the next block while this one is stored
        i0, i1 = ranges[b]
        part = {k: v[i0:i1] for k, v in flat.items()}
        block_key = key if len(ranges) == 1 else jax.random.fold_in(key, b)
        if spec.complete is not None:
            part = spec.complete(block_key, data, part, i1 - i0, **opts)
        ll = spec.log_likelihood(data, part, **opts)
        return part, ll, spec.step_log_likelihood(data, part, **opts) if steps else None

    following = compute(0)
    for b, (i0, i1) in enumerate(ranges):
        part, ll, steps_ll = following
        if b + 1 < len(ranges):
            following = compute(b + 1)
        part = {k: np.asarray(v) for k, v in part.items()}
        for name, v in part.items():
            if not np.isfinite(v).all():
                raise RuntimeError(f"internal error: non-finite draws of {name!r}; please report with the seed and data")
        ll = np.asarray(ll)
        if not np.isfinite(ll).all():
            raise RuntimeError("internal error: a non-finite participant log-likelihood; please report with the seed and data")
        store.put(i0, part, ll, None if steps_ll is None else np.asarray(steps_ll), big, kept)
        bar.update(i1 - i0, "draws")
    bar.close()


def _checkable(path):
    """The groups the convergence checks read, opened lazily (not the step-indexed ones)."""
    import h5netcdf
    import xarray as xr

    with h5netcdf.File(path, "r") as f:
        present = [g for g in ("posterior", "sample_stats", "svi") if g in f.groups]
    return az.InferenceData(**{g: xr.open_dataset(path, group=g, engine="h5netcdf") for g in present})


def _close(idata) -> None:
    for group in idata.groups():
        idata[group].close()


def _report(idata, spec, method, progress=False):
    post = idata.posterior
    size = sum(int(np.prod(v.shape)) for v in post.data_vars.values())
    loud = progress and method == "nuts" and size > 5e7
    if loud:
        start = time.perf_counter()
        print(f"diagnostics: {size:.3g} draws of {sum(1 for _ in post.data_vars)} variables, a chunk of participants "
              "at a time ...", file=sys.stderr, flush=True)
    report = convergence(idata, summary(idata) if method == "nuts" else None)
    if loud:
        print(f"diagnostics: done ({time.perf_counter() - start:.1f} s)", file=sys.stderr, flush=True)
    if not report["converged"]:
        thin = int(idata.posterior.attrs.get("thin", 1))
        hint = (f" (every {thin}th draw was kept to bound the output: more draws, --thin 1 or --thin "
                f"{max(1, thin // 2)}, give R-hat and ESS more to work with)" if thin > 1 else "")
        warnings.warn(f"fit diagnostics: {spec.name} by {method} did not converge: " + "; ".join(report["problems"]) + hint,
                      ConvergenceWarning, stacklevel=3)
    return report


def _checked(idata, spec, method, progress=False):
    report = _report(idata, spec, method, progress)
    idata_mod.set_attrs(idata, converged=report["converged"])
    return idata


def _shard(spec, data, opts):
    """``(hook data, sampler data or None)`` of ``fit(..., shard=True)`` (see `HumanModel.shard_pad`).

    Without ``shard_pad`` the features are split and both the hooks and the sampler read
    them (None: the sampler takes `HumanModel.sampler_data` of them). With it the hooks get
    the features unchanged and the sampler its part of them, zero-padded and split.
    """
    if not spec.sharded_fields:
        raise InputError(f"shard=True: the {spec.name} model has no count rows to shard")
    mesh = shard_mod.data_mesh()
    if not spec.shard_pad:
        return shard_mod.shard_data(data, spec.sharded_fields, mesh), None
    part = spec.sampler_data(data, **opts) if spec.sampler_data is not None else data
    return data, shard_mod.shard_data(part, spec.sharded_fields, mesh, pad=True)


def _sample(spec, data, opts, run, key, progress, sampled=None):
    """Run the sampler on the model's latent sites (none left: the "exact" path).

    ``sampled``: the sampler's data if already made (`_shard`), else `HumanModel.sampler_data`
    of the features ``data``; the ``init`` hook gets ``data``.
    """
    features = data
    if sampled is not None:
        data = sampled
    elif spec.sampler_data is not None:
        data = spec.sampler_data(data, **opts)
    arrays, static = split_static(data)
    model = spec.numpyro_model
    model_opts = spec.model_options(opts)
    if not latent_site_names(lambda a: model(join_static(a, static), **model_opts), arrays):
        return Draws({}, {}, np.zeros(0), "exact")
    label = f"{spec.name} {run['method']}"
    init = None
    if spec.init is not None:  # the model's own starting points, seeded from the fit's key
        init_seed = int(jax.random.randint(jax.random.fold_in(key, 1), (), 0, 2**31 - 1))
        init = spec.init(init_seed, features, run.get("chains", 1), **opts)
    if run["method"] == "nuts":
        return run_nuts(model, key, data, options=model_opts, chains=run["chains"], draws=run["draws"], warmup=run["warmup"],
                        progress=progress, target_accept_prob=run["target_accept_prob"], label=label, init_params=init,
                        precision=run["precision"])
    return run_svi(model, key, data, options=model_opts, steps=run["svi_steps"], learning_rate=run["learning_rate"],
                   draws=run["draws"], progress=progress, label=label,
                   init_params=None if init is None else {k: v[0] for k, v in init.items()})


def _prior(spec, data, opts, key, num, names=None):
    if spec.prior is not None:
        draws = spec.prior(key, data, num, **opts)
    else:
        from numpyro.infer import Predictive

        draws = Predictive(spec.numpyro_model, num_samples=num)(key, data, **spec.model_options(opts))
    return {name: np.asarray(v)[None] for name, v in draws.items() if names is None or name in names}
