"""NUTS and SVI as compiled programs that are built once and reused.

A *program* is keyed on the model function, the static part of its data and its options,
and the sampler's static settings; its jitted pieces take the data's arrays as arguments.
A second fit on data of the same shapes therefore reuses the compiled sampler, and, since
no host callback is compiled in, JAX's persistent compilation cache (`coadapt.cache`)
serves a new process too. Progress comes from running the sampler in equal chunks from
Python: one bar (or plain lines when stderr is not a terminal) for all chains.

Both runners return a `Draws` of plain numpy arrays with leading ``[chain, draw]`` axes.
"""

from __future__ import annotations

import contextlib
import functools
import math
import sys
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from numpyro.distributions.transforms import biject_to
from numpyro.handlers import seed, substitute, trace
from numpyro.infer import SVI, Trace_ELBO, init_to_mean
from numpyro.infer.autoguide import AutoNormal
from numpyro.infer.hmc import hmc
from numpyro.infer.util import constrain_fn, find_valid_initial_params, potential_energy

from coadapt.errors import InputError
from coadapt.inference.shard import is_sharded
from coadapt.pytrees import join_static, split_static


class Draws(NamedTuple):
    """Posterior draws and sampler statistics.

    Attributes:
      samples: site name -> ``[chain, draw, ...]`` arrays.
      stats: statistic name -> ``[chain, draw]`` arrays (NUTS: ``diverging``, ``lp``,
        ``energy``, ``acceptance_rate``, ``n_steps``, ``tree_depth``, ``step_size``).
      losses: ``[steps]`` SVI loss trace, the negative ELBO (empty for NUTS).
      method: ``"nuts"``, ``"svi"`` or ``"exact"``.
      precision: the floating type the sampler ran in (``"float32"`` or ``"float64"``).
    """

    samples: dict
    stats: dict
    losses: np.ndarray
    method: str
    precision: str = "float32"


# --- data with a static part ----------------------------------------------------------------


def _bound_model(model, static, options: tuple):
    """``arrays -> model(join_static(arrays, static), **options)`` as a numpyro model."""

    def bound(arrays):
        return model(join_static(arrays, static), **dict(options))

    return bound


def freeze(options: dict | None) -> tuple:
    """Hashable ``(name, value)`` pairs of model options (arrays and lists become tuples)."""

    def one(v):
        if isinstance(v, (np.ndarray, jax.Array, list)):
            return tuple(np.asarray(v).tolist())
        return v

    return tuple(sorted((k, one(v)) for k, v in (options or {}).items()))


def chain_method(chains: int) -> str:
    """``"parallel"`` when there is one device per chain, else ``"vectorized"``."""
    return "parallel" if jax.local_device_count() >= chains > 1 else "vectorized"


# --- progress ----------------------------------------------------------------------------------


class Progress:
    """One progress display for a whole run: a tqdm bar on a terminal, else a few plain lines."""

    def __init__(self, label: str, total: int, enabled: bool, file=None):
        self.label, self.total, self.done = label, total, 0
        self.file = sys.stderr if file is None else file
        self.enabled = enabled
        self.bar = None
        self.next_line = 0.0
        self.start = time.perf_counter()
        if enabled and getattr(self.file, "isatty", lambda: False)():
            from tqdm.auto import tqdm

            self.bar = tqdm(total=total, desc=label, file=self.file, leave=False, dynamic_ncols=True)

    def update(self, n: int, phase: str, note: str = "") -> None:
        self.done += n
        if not self.enabled:
            return
        if self.bar is not None:
            self.bar.set_description(f"{self.label} {phase}", refresh=False)
            if note:
                self.bar.set_postfix_str(note, refresh=False)
            self.bar.update(n)
        elif self.done >= self.next_line * self.total or self.done == self.total:
            seconds = time.perf_counter() - self.start
            print(f"{self.label}: {phase} {self.done}/{self.total} ({seconds:.1f} s){'  ' + note if note else ''}",
                  file=self.file, flush=True)
            self.next_line = math.floor(self.done / self.total * 4 + 1) / 4  # a line every quarter

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def chunk_size(warmup: int, draws: int, target_chunks: int = 20) -> int:
    """The largest divisor of ``gcd(warmup, draws)`` giving at least ``target_chunks`` chunks.

    Every chunk has the same length, so the chunk function compiles once.

    Example:
      >>> chunk_size(1000, 1000), chunk_size(300, 200), chunk_size(0, 50)
      (100, 25, 2)
    """
    g = math.gcd(warmup, draws) or max(warmup, draws, 1)
    limit = max(1, (warmup + draws) // target_chunks)
    return max(d for d in range(1, g + 1) if g % d == 0 and d <= limit)


# --- NUTS --------------------------------------------------------------------------------------


class _NutsProgram:
    """Jitted init and chunk functions of NUTS for one model and static settings."""

    def __init__(self, model, static, options, *, chains, warmup, method, target_accept_prob, dense_mass, max_tree_depth):
        bound = _bound_model(model, static, options)
        self.bound = bound
        init_kernel, sample_kernel = hmc(potential_fn_gen=lambda arrays: (lambda z: potential_energy(bound, (arrays,), {}, z)),
                                         algo="NUTS")

        def init_one(key, arrays, given):
            key_init, key_run = jax.random.split(key)
            if given is None:
                # the prior mean (no sampling: init_to_median's draws compile a gamma sampler, seconds on CPU),
                # jittered per chain in the unconstrained space so that R-hat sees dispersed starts
                info, valid = find_valid_initial_params(key_init, bound, init_strategy=init_to_mean, model_args=(arrays,),
                                                        prototype_params=prototype(bound, key_init, arrays))
                leaves, treedef = jax.tree_util.tree_flatten(info[0])
                noise = jax.random.split(key_init, len(leaves) + 1)[1:]
                z0 = jax.tree_util.tree_unflatten(treedef, [v + 0.3 * jax.random.normal(k, jnp.shape(v))
                                                            for v, k in zip(leaves, noise)])
            else:  # the model's own starting points (unconstrained), one per chain
                z0 = given
                energy = potential_energy(bound, (arrays,), {}, z0)
                valid = jnp.isfinite(energy)
            state = init_kernel(z0, warmup, target_accept_prob=target_accept_prob, dense_mass=dense_mass,
                                max_tree_depth=max_tree_depth, model_args=(arrays,), rng_key=key_run)
            return state, valid

        def chunk_one(state, arrays, length):
            def step(s, _):
                s = sample_kernel(s, model_args=(arrays,))
                z = constrain_fn(bound, (arrays,), {}, s.z, return_deterministic=True)
                return s, (z, s.diverging, s.potential_energy, s.energy, s.accept_prob, s.num_steps, s.adapt_state.step_size)

            return jax.lax.scan(step, state, None, length=length)

        if method == "parallel":
            # in_axes spelled out per data leaf: JAX 0.10's pmap mis-broadcasts a bare None over a
            # list of two or more arrays (it splits them over the devices)
            init_p = functools.lru_cache(lambda n: jax.pmap(init_one, in_axes=(0, (None,) * n, 0)))
            chunk_p = functools.lru_cache(lambda n: jax.pmap(chunk_one, in_axes=(0, (None,) * n, None),
                                                             static_broadcasted_argnums=(2,)))
            self.init = lambda keys, arrays, given: init_p(len(arrays))(keys, tuple(arrays), given)
            self.chunk = lambda state, arrays, length: chunk_p(len(arrays))(state, tuple(arrays), length)
        else:
            self.init = jax.jit(jax.vmap(init_one, in_axes=(0, None, 0)))
            self.chunk = jax.jit(jax.vmap(chunk_one, in_axes=(0, None, None)), static_argnums=(2,))


def latent_sites(model, key, data) -> dict:
    """The latent (not observed, continuous) sample sites of ``model(data)``: name -> trace site."""
    tr = trace(seed(model, key)).get_trace(data)
    return {name: site for name, site in tr.items()
            if site["type"] == "sample" and not site["is_observed"] and not site["fn"].support.is_discrete}


def latent_site_names(model, data) -> tuple:
    """The names of `latent_sites`, found by abstract tracing (nothing runs or compiles)."""
    names = []

    def probe(arrays):
        names.extend(latent_sites(model, jax.random.PRNGKey(0), arrays))
        return jnp.zeros(())

    jax.eval_shape(probe, data)
    return tuple(names)


def prototype(model, key, data) -> dict:
    """Unconstrained values of every latent site (the structure NUTS samples)."""
    return {name: biject_to(site["fn"].support).inv(site["value"]) for name, site in latent_sites(model, key, data).items()}


_PROGRAMS: dict = {}
_MAX_PROGRAMS = 32


def _program(factory, key):
    if key not in _PROGRAMS:
        if len(_PROGRAMS) >= _MAX_PROGRAMS:  # drop the oldest: the cache must not grow without bound
            _PROGRAMS.pop(next(iter(_PROGRAMS)))
        _PROGRAMS[key] = factory()
    return _PROGRAMS[key]


def num_programs() -> int:
    """How many compiled sampler programs are cached in this process."""
    return len(_PROGRAMS)


PRECISIONS = ("auto", "float32", "float64")

X64_LOG_DENSITY = 1.5e5
"""The magnitude of the log density past which ``precision="auto"`` samples in float64.

A float32 log density of magnitude ``|U|`` carries rounding noise of about ``3e-7 |U|``
(measured on BAM's collapsed model: sd 3.9 at ``|U| = 1.2e7``, a million participants).
NUTS accepts on energy differences, so that noise shrinks the adapted step size to nothing
and every tree runs to its maximum depth; at 1.5e5 it is about 0.05, well below the energy
errors of a good trajectory."""


def needs_float64(potential_energy) -> bool:
    """Whether a float32 log density of this size is too coarse for NUTS (see `X64_LOG_DENSITY`).

    Example:
      >>> needs_float64(-1.2e4), needs_float64([-3.0e5, -2.9e5])
      (False, True)
    """
    value = np.max(np.abs(np.asarray(potential_energy, np.float64)))
    return bool(np.isfinite(value) and value > X64_LOG_DENSITY)


@functools.lru_cache(maxsize=8)
def _start_energy_program(model, static, options):
    bound = _bound_model(model, static, options)

    def energy(key, arrays, given):
        if given is None:  # NUTS's default start: the prior mean (numpyro's init_to_mean)
            tr = trace(seed(substitute(bound, substitute_fn=init_to_mean), key)).get_trace(arrays)
            given = {name: biject_to(site["fn"].support).inv(site["value"]) for name, site in tr.items()
                     if site["type"] == "sample" and not site["is_observed"] and not site["fn"].support.is_discrete}
        return potential_energy(bound, (arrays,), {}, given)

    return jax.jit(energy)


def start_energy(model, key, data, options: dict | None = None, init_params: dict | None = None):
    """The float32 potential energy (minus the log density) where NUTS starts its first chain.

    The forward pass only, compiled on its own: `run_nuts` reads it to choose the sampler's
    precision before it compiles the sampler (`needs_float64`).

    Example:
      >>> import jax, numpyro, numpyro.distributions as dist
      >>> def model(data):
      ...     numpyro.sample("x", dist.Normal(0.0, 1.0), obs=data["y"])
      ...     numpyro.sample("mu", dist.Normal(0.0, 1.0))
      >>> round(float(start_energy(model, jax.random.PRNGKey(0), {"y": jax.numpy.zeros(())})), 4)  # log(2 pi)
      1.8379
    """
    arrays, static = split_static(data)
    given = None if init_params is None else {k: jnp.asarray(v)[0] for k, v in init_params.items()}
    return _start_energy_program(model, static, freeze(options))(key, arrays, given)


def _float64(tree):
    return jax.tree_util.tree_map(lambda a: a.astype(jnp.float64) if jnp.issubdtype(a.dtype, jnp.floating) else a, tree)


def run_nuts(model, key, data, *, options: dict | None = None, chains: int = 4, draws: int = 1000, warmup: int = 1000,
             progress: bool = True, target_accept_prob: float = 0.8, dense_mass: bool = False, max_tree_depth: int = 10,
             label: str = "nuts", init_params: dict | None = None, precision: str = "auto") -> Draws:
    """NUTS with ``chains`` chains on ``model(data, **options)``, in parallel across devices where there are enough.

    Args:
      model: a numpyro model ``(data, **options)``.
      key: PRNG key.
      data: a pytree; its arrays are traced, the rest is static (see `coadapt.pytrees.split_static`).
      options: hashable keyword arguments of the model.
      init_params: optional starting points, site -> ``[chains, ...]`` in numpyro's
        unconstrained space (default: the prior mean, jittered per chain).
      precision: ``"float32"``, ``"float64"``, or ``"auto"``: float32 unless the log density at
        the starting points is too large for float32 rounding (`needs_float64`: a sum over
        hundreds of thousands of participants), then float64 for the whole run. The draws are
        returned as float32 either way, the statistics as float64.

    Example:
      >>> import jax, numpyro, numpyro.distributions as dist
      >>> def model(data):
      ...     numpyro.sample("x", dist.Normal(data["mu"]))
      >>> d = run_nuts(model, jax.random.PRNGKey(0), {"mu": jax.numpy.ones(())}, chains=2, draws=50, warmup=50, progress=False)
      >>> d.samples["x"].shape, d.stats["energy"].shape
      ((2, 50), (2, 50))
    """
    if precision not in PRECISIONS:
        raise ValueError(f"precision={precision!r}: expected one of {', '.join(PRECISIONS)}")
    arrays, static = split_static(data)
    opts = freeze(options)
    # data sharded over devices (`coadapt.inference.shard`): the chains run vectorised on the mesh
    method = "vectorized" if is_sharded(arrays) else chain_method(chains)
    settings = dict(chains=chains, warmup=warmup, method=method, target_accept_prob=float(target_accept_prob),
                    dense_mass=bool(dense_mass), max_tree_depth=int(max_tree_depth))
    keys = jax.random.split(key, chains)
    given = None if init_params is None else {k: jnp.asarray(v) for k, v in init_params.items()}
    if given is not None and any(np.shape(v)[0] != chains for v in given.values()):
        raise InputError(f"init_params: every site needs a leading axis of {chains} chains")
    wide = precision == "float64" or bool(jax.config.jax_enable_x64)

    def start():
        prog = _program(lambda: _NutsProgram(model, static, opts, **settings),
                        ("nuts", model, static, opts, tuple(sorted(settings.items())), wide))
        state, valid = prog.init(keys, arrays, given)
        if not bool(np.all(np.asarray(valid))):
            raise InputError("NUTS found no initial values with a finite log density and gradient: the data may be "
                             "impossible under the model (an action of probability zero?)")
        return prog, state

    if precision == "auto" and not wide:
        # the forward pass at the start compiles in a fraction of the sampler's time: the sampler
        # is then compiled once, in the precision it runs in
        energy = float(start_energy(model, keys[0], data, options, init_params))
        if needs_float64(energy):
            if progress:
                print(f"{label}: the log density is about {abs(energy):.3g}, too large for float32 rounding; "
                      "sampling in float64", file=sys.stderr, flush=True)
            wide = True
    with jax.enable_x64(True) if wide else contextlib.nullcontext():
        if wide:
            arrays, given = _float64(arrays), _float64(given)
        prog, state = start()
        z, stats = _nuts_chunks(prog, state, arrays, chains, warmup, draws, label, progress)
    if wide and not jax.config.jax_enable_x64:  # float64 only inside the sampler: the rest of the fit sees float32
        z = {k: v.astype(np.float32) if v.dtype == np.float64 else v for k, v in z.items()}
    return Draws(z, stats, np.zeros(0), "nuts", "float64" if wide else "float32")


def _nuts_chunks(prog, state, arrays, chains, warmup, draws, label, progress):
    size = chunk_size(warmup, draws)
    bar = Progress(label, warmup + draws, progress)
    collected = []
    divergences = 0
    try:
        for i in range((warmup + draws) // size):
            state, out = prog.chunk(state, arrays, size)
            phase = "warmup" if i < warmup // size else "sample"
            if phase == "sample":
                out = jax.device_get(out)
                collected.append(out)
                divergences += int(np.sum(out[1]))
            else:
                jax.block_until_ready(state)
            bar.update(size * 1, phase, f"{divergences} divergences" if phase == "sample" else "")
    finally:
        bar.close()
    z = {k: np.concatenate([c[0][k] for c in collected], axis=1) for k in collected[0][0]} if collected else {}
    cat = lambda j: np.concatenate([c[j] for c in collected], axis=1) if collected else np.zeros((chains, 0))  # noqa: E731
    num_steps = cat(5).astype(np.int64)
    stats = {
        "diverging": cat(1).astype(bool),
        "lp": -cat(2).astype(np.float64),
        "energy": cat(3).astype(np.float64),
        "acceptance_rate": cat(4).astype(np.float64),
        "n_steps": num_steps,
        "tree_depth": (np.floor(np.log2(np.maximum(num_steps, 1))) + 1).astype(np.int64),
        "step_size": cat(6).astype(np.float64),
    }
    return z, stats


# --- SVI ------------------------------------------------------------------------------------------


class _SviProgram:
    """A guide, an SVI object and jitted chunks of optimisation steps for one model."""

    def __init__(self, model, static, options, *, steps, learning_rate, num_draws):
        bound = _bound_model(model, static, options)
        schedule = optax.warmup_cosine_decay_schedule(
            init_value=learning_rate / 10, peak_value=learning_rate, warmup_steps=max(1, steps // 20),
            decay_steps=steps, end_value=learning_rate / 100,
        )
        self.guide = AutoNormal(bound, init_loc_fn=init_to_mean)
        self.svi = SVI(bound, self.guide, optax.adam(schedule), Trace_ELBO())

        def chunk(state, arrays, length):
            return jax.lax.scan(lambda s, _: self.svi.update(s, arrays), state, None, length=length)

        self.chunk = jax.jit(chunk, static_argnums=(2,))
        self.sample = jax.jit(lambda key, params, arrays: self.guide.sample_posterior(key, params, arrays, sample_shape=(num_draws,)))
        self.init = jax.jit(lambda key, arrays: self.svi.init(key, arrays))

        def with_locs(state, locs):  # the guide's means moved to given unconstrained values
            params = dict(self.svi.optim.get_params(state.optim_state))
            params.update({f"{name}_auto_loc": jnp.asarray(v, params[f"{name}_auto_loc"].dtype) for name, v in locs.items()})
            return type(state)(self.svi.optim.init(params), state.mutable_state, state.rng_key)

        self.with_locs = jax.jit(with_locs)


def run_svi(model, key, data, *, options: dict | None = None, steps: int = 3000, learning_rate: float = 0.05,
            draws: int = 4000, progress: bool = True, label: str = "svi", init_params: dict | None = None) -> Draws:
    """SVI with Adam under a warmup-cosine learning-rate schedule; ``draws`` draws from the guide.

    The guide is `AutoNormal` (a diagonal normal in the unconstrained space), its means at
    the prior mean or at ``init_params`` (site -> unconstrained value, without a chain
    axis). Draws come as one chain of ``draws``; ``losses`` is the whole negative-ELBO trace.

    Example:
      >>> import jax, numpyro, numpyro.distributions as dist
      >>> def model(data):
      ...     numpyro.sample("x", dist.Normal(data["mu"], 1.0))
      >>> d = run_svi(model, jax.random.PRNGKey(0), {"mu": jax.numpy.full((), 3.0)}, steps=500, draws=100, progress=False)
      >>> d.samples["x"].shape, d.losses.shape
      ((1, 100), (500,))
    """
    arrays, static = split_static(data)
    opts = freeze(options)
    settings = dict(steps=int(steps), learning_rate=float(learning_rate), num_draws=int(draws))
    # the guide fixes its parameters' shapes at its first init: one program per data shape
    shapes = tuple((tuple(np.shape(a)), str(jnp.result_type(a))) for a in jax.tree_util.tree_leaves(arrays))
    prog = _program(lambda: _SviProgram(model, static, opts, **settings),
                    ("svi", model, static, opts, tuple(sorted(settings.items())), shapes))
    key_init, key_draw = jax.random.split(key)
    state = prog.init(key_init, arrays)
    if init_params is not None:
        shapes = {k: np.shape(v) for k, v in jax.eval_shape(prog.svi.optim.get_params, state.optim_state).items()}
        for name, value in init_params.items():
            if shapes.get(f"{name}_auto_loc") != np.shape(value):
                raise InputError(f"init_params: the guide has no site {name!r} of shape {np.shape(value)}")
        state = prog.with_locs(state, dict(init_params))
    size = chunk_size(0, steps)
    bar = Progress(label, steps, progress)
    losses = []
    try:
        for _ in range(steps // size):
            state, loss = prog.chunk(state, arrays, size)
            loss = np.asarray(loss, np.float64)
            losses.append(loss)
            bar.update(size, "optimise", f"loss {loss[-1]:.4g}")
    finally:
        bar.close()
    params = prog.svi.get_params(state)
    post = jax.device_get(prog.sample(key_draw, params, arrays))
    samples = {k: np.asarray(v)[None] for k, v in post.items()}
    return Draws(samples, {}, np.concatenate(losses), "svi")


def svi_convergence(losses, window: float = 0.1) -> dict:
    """Is the ELBO still moving? Compare the means of the last two ``window`` shares of the trace.

    Converged when the change between them is below twice its standard error or below
    1e-3 of the loss (relative). Returns ``{"elbo", "elbo_change", "elbo_change_se", "converged"}``.

    Example:
      >>> import numpy as np
      >>> flat = 100 + np.random.default_rng(0).normal(size=2000)
      >>> svi_convergence(flat)["converged"], svi_convergence(np.linspace(200, 100, 2000))["converged"]
      (True, False)
    """
    losses = np.asarray(losses, np.float64)
    n = max(2, int(len(losses) * window))
    last, prev = losses[-n:], losses[-2 * n : -n]
    change = float(prev.mean() - last.mean())
    se = float(np.sqrt(last.var(ddof=1) / n + prev.var(ddof=1) / n))
    converged = abs(change) <= 2 * se or abs(change) <= 1e-3 * max(1.0, abs(float(last.mean())))
    return {"elbo": -float(last.mean()), "elbo_change": change, "elbo_change_se": se, "converged": bool(converged)}
