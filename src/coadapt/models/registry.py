"""The registry of human models: one `HumanModel` per name.

A model is one module that builds a `HumanModel` and calls `register_model`; then
``coadapt.inference.fit(sessions, task, model=name)`` (and ``coadapt fit <name>``) fit it,
and the simulator and planners use its ``human_policy`` and ``action_probs``.
See docs/custom_models.md for a worked example.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple


class HumanModel(NamedTuple):
    """Everything coadapt needs to know about one human model.

    Attributes:
      name: registry name, e.g. ``"bam"``.
      action_probs: the pure JAX function giving the person's action probabilities.
      features: ``(sessions, task, **options) -> features`` computed once from the logs.
      numpyro_model: the model as a plain numpyro function of the features (observation
        ``None`` gives the prior predictive).
      fit: ``(sessions, task, **options) -> arviz.InferenceData``.
      human_policy: ``(task, **options) -> coadapt.tasks.HumanPolicy`` for the simulator.
      description: one line for ``--help`` and listings.
    """

    name: str
    action_probs: Callable[..., Any]
    features: Callable[..., Any]
    numpyro_model: Callable[..., Any]
    fit: Callable[..., Any]
    human_policy: Callable[..., Any] | None = None
    description: str = ""


_MODELS: dict[str, HumanModel] = {}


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
    _MODELS[spec.name] = spec
    return spec


def get_model(name: str) -> HumanModel:
    """The `HumanModel` registered as ``name``."""
    if name not in _MODELS:
        raise KeyError(f"unknown human model {name!r} (known: {', '.join(model_names())})")
    return _MODELS[name]


def model_names() -> list[str]:
    """Names of the registered models, sorted."""
    return sorted(_MODELS)


def _fit_bam(sessions, task, **options):
    from coadapt.inference.bam_fit import fit_bam

    return fit_bam(sessions, task, **options)


def _register_bam() -> None:
    from coadapt.models import bam, bam_model

    register_model(
        HumanModel(
            name="bam",
            action_probs=bam.action_probs,
            features=bam.features,
            numpyro_model=bam_model.bam_counts,
            fit=_fit_bam,
            human_policy=bam.human_policy,
            description="bounded-memory adaptation model (BAM paper Sec. IV)",
        ),
        overwrite=True,
    )


_register_bam()
