"""The model registry, and the worked example of docs/custom_models.md fitted by name."""

import pathlib
import re
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from coadapt.inference import fit
from coadapt.models import bam, get_model, model_names
from coadapt.robots import fixed_robot
from coadapt.tasks import simulate, table_carrying

DOC = pathlib.Path(__file__).resolve().parents[1] / "docs" / "custom_models.md"


def load_doc_module():
    """The first python block of the doc, run as a module (it registers "bam-eps")."""
    code = re.findall(r"```python\n(.*?)```", DOC.read_text(), flags=re.S)[0]
    module = types.ModuleType("bam_eps_doc")
    exec(compile(code, str(DOC), "exec"), module.__dict__)
    return module


def test_bam_is_registered():
    spec = get_model("bam")
    assert "bam" in model_names()
    assert spec.action_probs is bam.action_probs
    task = table_carrying()
    logs, _ = simulate(task, fixed_robot(task), spec.human_policy(task, 3), bam.Params.create([0.5]), jax.random.PRNGKey(0), 1)
    assert logs.num_participants == 1


def test_unknown_model_is_refused():
    with pytest.raises(KeyError, match="unknown human model 'nope'"):
        get_model("nope")


def test_custom_model_from_the_docs_fits_by_name():
    module = load_doc_module()
    assert "bam-eps" in model_names()
    task = table_carrying(max_steps=25)
    eps = jnp.array([0.02, 0.02, 0.3, 0.3, 0.02, 0.3])
    alpha = jnp.array([0.2, 0.7, 0.2, 0.7, 0.5, 0.5])
    params = bam.Params(alpha, eps, jnp.full(6, task.preferred_mode, jnp.int32))
    logs, _ = simulate(task, fixed_robot(task), module.human_policy(task, 3), params, jax.random.PRNGKey(3), 6, 25)
    post = fit(logs, task, model="bam-eps", chains=2, draws=300, warmup=300, progress=False)
    assert post.posterior["eps"].dims == ("chain", "draw", "participant")
    assert list(post.posterior["participant"].values) == list(logs.participant_ids)
    eps_mean = post.posterior["eps"].mean(("chain", "draw")).values
    assert eps_mean[[2, 3, 5]].min() > eps_mean[[0, 1, 4]].max()  # sloppy participants found
    assert post.log_likelihood["by_participant"].shape == (2, 300, 6)
