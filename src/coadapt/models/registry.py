"""The registry of human models: one `HumanModel` per name, the shared fit pipeline's input.

A model family registers a `HumanModel`: its action probabilities (the one definition the
simulator, the numpyro model and the planners share), how to compute its data from logs,
its numpyro model, and the participant log-likelihood that model comparison leaves out.
`coadapt.inference.fit(sessions, task, model=name)` and ``coadapt fit <name>`` then fit it
through one pipeline (features → sampler → optional hooks → InferenceData); the command line
builds ``coadapt fit <name>``'s options from `HumanModel.options`.

Models in other packages register through the ``coadapt.models`` entry-point group (as
pytest finds its plugins): an entry point names a module (or a callable) that, imported
(or called), calls `register_model`. See docs/custom_models.md for a worked example.

The log-likelihood contract (one thing for every model, checked by tests): the
``log_likelihood`` hook returns ``[D, P]`` values, ``log p(y_i | theta_d)``: participant i's
logged data given draw d of the *population-level* parameters, with participant i's own
parameters integrated out against their prior given theta_d. Leaving one participant out of
PSIS-LOO is then leaving one person out, and two models' values are comparable. A model
without population-level parameters integrates each participant's parameters against their
fixed prior (the value is the same for every draw).
"""

from __future__ import annotations

from importlib import metadata
from typing import Any, Callable, NamedTuple

import numpy as np

ENTRY_POINT_GROUP = "coadapt.models"


STEP_LABELS_MAX = 10**6
"""Past this many logged steps the ``step`` coordinate is positions, not ``"<session>/<t>"``
labels: millions of string labels make every reader build a string index (seconds per million);
``constant_data``'s ``step_session`` and ``step_t`` then say where each step is."""


def step_labels(step_session, step_t) -> np.ndarray:
    """The ``step`` coordinate of a fit's step-indexed groups (`HumanModel.describe`'s ``coords``).

    Example:
      >>> step_labels(np.array(["s1", "s1", "s2"]), np.array([0, 1, 0])).tolist()
      ['s1/0', 's1/1', 's2/0']
    """
    if len(step_t) > STEP_LABELS_MAX:
        return np.arange(len(step_t))
    return np.char.add(np.char.add(np.asarray(step_session).astype(str), "/"), np.asarray(step_t).astype(str))


class Option(NamedTuple):
    """One option of a model: a keyword of `fit` and an option of ``coadapt fit <name>``.

    Attributes:
      name: the keyword, e.g. ``"alpha_prior"`` (the command line spells it ``--alpha-prior``).
      default: the default value (hashable: tuples, not lists).
      help: one line for ``--help``.
      parse: ``str -> value`` for the command line (default: the default's type; ``float``
        when the default is None).
      choices: the allowed values, or None.
      check: ``value -> message or None``: a message says what is wrong with a value.
      cli: False hides the option from the command line (library-only options).
      model: False keeps the option from the numpyro model (it shapes the data and the
        hooks only), so fits differing only in it share one compiled sampler.
    """

    name: str
    default: Any
    help: str
    parse: Callable[[str], Any] | None = None
    choices: tuple | None = None
    check: Callable[[Any], str | None] | None = None
    cli: bool = True
    model: bool = True


class HumanModel(NamedTuple):
    """Everything coadapt needs to know about one human model.

    Letters: D posterior draws, P participants, N logged steps.

    Attributes:
      name: registry name, e.g. ``"bam"``.
      description: one line for ``--help`` and ``coadapt models``.
      action_probs: the pure JAX function giving the person's action probabilities.
      features: ``(sessions, task, **options) -> data``: a pytree of arrays computed once
        from the logs (everything the numpyro model and the hooks need).
      numpyro_model: ``(data, **options)``: a plain numpyro model; per-participant sites
        live in ``numpyro.plate("participant", P)``.
      log_likelihood: ``(data, draws, **options) -> [D, P]`` under the contract in the module
        docstring; ``draws`` maps site names to ``[D, ...]`` arrays.
      participant_sites: posterior variables with a trailing participant axis.
      options: the model's `Option` s (their defaults are the model's defaults).
      human_policy: ``(task, **options) -> coadapt.tasks.HumanPolicy`` for the simulator.
      complete: optional ``(key, data, draws, num_draws, **options) -> draws``: add what the
        sampler did not sample (e.g. BAM's Rao-Blackwellised alpha draws).
      step_log_likelihood: optional ``(data, draws, **options) -> [D, N]`` per logged step.
      prior: optional ``(key, data, num_draws, **options) -> draws`` of every posterior
        variable from the prior (default: numpyro's ``Predictive`` of the model).
      check: optional ``(data, sessions, **options)`` raising `coadapt.errors.InputError` before
        any sampling (e.g. an observation impossible under every parameter value).
      describe: optional ``(data, sessions, task, **options) -> dict`` with keys
        ``observed``, ``constant``, ``coords``, ``dims``, ``attrs`` for the InferenceData
        (``dims`` may name the dims of posterior variables too).
      init: optional ``(seed, data, num_chains, **options) -> {site: [C, ...]}``: NUTS's
        starting points in numpyro's unconstrained space, one per chain (SVI starts its
        guide at chain 0's), from the features (not `sampler_data`'s part of them);
        default: the prior mean, jittered.
      observation: the name of the observed variable in the log-likelihood groups.
      select: optional ``(option, flag, default, pad)``: the option that model selection
        runs over (``num_types``), the command line's flag for its largest value
        (``k_max``), that flag's default, and an option (or None) set to the largest value
        in every fit so that all share one compiled sampler (``type_slots``);
        ``coadapt fit <name>`` then fits ``1 .. max`` and keeps one by PSIS-LOO
        (`coadapt.inference.fit_selected`).
      summarize: optional ``idata -> dict``: the ``--summary`` JSON of ``coadapt fit <name>``
        (default: `coadapt.inference.summary_json`).
      headline: the posterior variables the printed summary shows (default: all; the
        convergence checks always cover all).
      participant_values: optional ``options -> int``: participant-indexed posterior values
        per participant and draw, for the fit's output plan (default: one per
        participant site).
      sampler_data: optional ``(data, **options) -> data``: the part of the features the
        numpyro model reads (default: all of them). The sampler's compiled chunks take it as
        an argument at every call, copied to every device when chains run in parallel, so
        per-step arrays the model does not read are better left out.
      sharded_fields: dotted paths into the features whose arrays ``fit(..., shard=True)``
        splits along their first axis over the devices (`coadapt.inference.shard`): the
        unique count rows the log-density sums over.
      shard_pad: how ``fit(..., shard=True)`` splits ``sharded_fields``. False (BAM, habit):
        the features themselves are split (their rows padded to a power of two when they
        are computed, so the device count must divide them), and the hooks read them
        sharded. True (types): only the sampler's data (`sampler_data`'s, which must keep
        the fields) is split, its rows first padded with zeros to a multiple of the device
        count, so a zero row must add nothing to the log-density (a participant without
        counts); the hooks (``init``, ``complete``, ``log_likelihood``, ``describe``,
        ``prior``) get the features as computed, unpadded and unsharded.
    """

    name: str
    description: str
    action_probs: Callable[..., Any]
    features: Callable[..., Any]
    numpyro_model: Callable[..., Any]
    log_likelihood: Callable[..., Any]
    participant_sites: tuple = ()
    options: tuple = ()
    human_policy: Callable[..., Any] | None = None
    complete: Callable[..., Any] | None = None
    step_log_likelihood: Callable[..., Any] | None = None
    prior: Callable[..., Any] | None = None
    check: Callable[..., Any] | None = None
    describe: Callable[..., Any] | None = None
    init: Callable[..., Any] | None = None
    observation: str = "human_action"
    select: tuple | None = None
    summarize: Callable[..., Any] | None = None
    headline: tuple = ()
    participant_values: Callable[[dict], int] | None = None
    sharded_fields: tuple = ()
    sampler_data: Callable[..., Any] | None = None
    shard_pad: bool = False

    def option(self, name: str) -> Option:
        for opt in self.options:
            if opt.name == name:
                return opt
        raise KeyError(name)

    def model_options(self, resolved: dict) -> dict:
        """The options the numpyro model takes (those with ``Option.model``)."""
        return {name: v for name, v in resolved.items() if self.option(name).model}

    def resolve(self, given: dict) -> dict:
        """The full options: ``given`` checked against `options`, defaults filled in.

        Raises:
          TypeError: an unknown option name (the message lists the valid ones).
          coadapt.errors.InputError: a value outside its choices or refused by its check.
        """
        from coadapt.errors import InputError

        known = {opt.name: opt for opt in self.options}
        unknown = sorted(set(given) - set(known))
        if unknown:
            raise TypeError(f"model {self.name!r} has no option {', '.join(map(repr, unknown))} "
                            f"(its options: {', '.join(known) or 'none'})")
        out = {}
        for name, opt in known.items():
            value = given.get(name, opt.default)
            if isinstance(value, list):
                value = tuple(value)
            if opt.choices is not None and value not in opt.choices:
                raise InputError(f"{self.name}: {name}={value!r} is not one of {', '.join(map(str, opt.choices))}")
            message = opt.check(value) if opt.check is not None else None
            if message:
                raise InputError(f"{self.name}: {name}={value!r}: {message}")
            out[name] = value
        return out


_MODELS: dict[str, HumanModel] = {}
_ENTRY_POINTS_LOADED = False


def register_model(spec: HumanModel, *, overwrite: bool = False) -> HumanModel:
    """Register ``spec`` under ``spec.name`` (refuses to replace one unless ``overwrite``).

    Example:
      >>> spec = get_model("bam")._replace(name="bam-copy")
      >>> _ = register_model(spec, overwrite=True)
      >>> "bam-copy" in model_names()
      True
    """
    if spec.name in _MODELS and not overwrite:
        raise ValueError(f"a human model named {spec.name!r} is already registered")
    names = [opt.name for opt in spec.options]
    if len(set(names)) != len(names):
        raise ValueError(f"model {spec.name!r}: option names repeat: {names}")
    _MODELS[spec.name] = spec
    return spec


def load_entry_points() -> list[str]:
    """Import the models other packages register under the ``coadapt.models`` entry points (once).

    Returns:
      The entry points that failed to load, as ``"name (error)"`` strings.
    """
    global _ENTRY_POINTS_LOADED
    if _ENTRY_POINTS_LOADED:
        return []
    _ENTRY_POINTS_LOADED = True
    failed = []
    for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
        try:
            obj = ep.load()
            if callable(obj):
                obj()
        except Exception as e:  # noqa: BLE001 - a broken plugin must not break coadapt
            failed.append(f"{ep.name} ({type(e).__name__}: {e})")
    return failed


def get_model(name: str) -> HumanModel:
    """The `HumanModel` registered as ``name`` (entry points included)."""
    if name not in _MODELS:
        load_entry_points()
    if name not in _MODELS:
        raise KeyError(f"unknown human model {name!r} (known: {', '.join(model_names())})")
    return _MODELS[name]


def model_names() -> list[str]:
    """Names of the registered models, sorted (entry points included)."""
    load_entry_points()
    return sorted(_MODELS)
