"""`fit`: fit a registered human model to logged sessions."""

from __future__ import annotations

from coadapt.models.registry import get_model


def fit(sessions, task, model: str = "bam", **options):
    """Fit the human model registered as ``model`` to ``sessions`` of ``task``.

    For BAM the options are those of `coadapt.inference.bam_fit.fit_features` plus
    ``k`` (history length, default 3) and ``preferred_mode``:
    ``alpha_prior="hierarchical"|"uniform"|"grid"``, ``alpha_grid``, ``eps=None|float``,
    ``method="nuts"|"svi"``, ``chains=4``, ``draws=1000``, ``warmup=1000``, ``seed=0``,
    ``progress=True``, ``collapse=True``, ``log_likelihood="auto"``.

    Returns:
      `arviz.InferenceData` (layout in `coadapt.inference.idata`).

    Example:
      >>> import jax
      >>> from coadapt.tasks import table_carrying, simulate
      >>> from coadapt.robots import fixed_robot
      >>> from coadapt.models import bam
      >>> task = table_carrying()
      >>> params = bam.Params.create(alpha=[0.2, 0.8], eps=0.05)
      >>> logs, _ = simulate(task, fixed_robot(task), bam.human_policy(task, 3), params, jax.random.PRNGKey(0), 2)
      >>> post = fit(logs, task, alpha_prior="grid", eps=0.05, progress=False)
      >>> post.posterior["alpha"].shape
      (4, 1000, 2)
    """
    return get_model(model).fit(sessions, task, **options)
