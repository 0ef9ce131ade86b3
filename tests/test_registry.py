"""The model registry, its log-likelihood contract, and the docs' worked example fitted by name and by entry point."""

import json
import pathlib
import re
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from coadapt.cli import main
from coadapt.inference import fit, summary
from coadapt.logs import write_logs
from coadapt.models import bam, get_model, model_names, registry
from coadapt.robots import fixed_robot
from coadapt.tasks import simulate, table_carrying

DOC = pathlib.Path(__file__).resolve().parents[1] / "docs" / "custom_models.md"
TASK = table_carrying(max_steps=25)


def doc_module_source() -> str:
    """The first python block of the doc: the module my_models/bam_eps.py."""
    return re.findall(r"```python\n(.*?)```", DOC.read_text(), flags=re.S)[0]


@pytest.fixture(scope="module")
def plugin(tmp_path_factory):
    """The doc's module as an installed package with a ``coadapt.models`` entry point."""
    root = tmp_path_factory.mktemp("site")
    (root / "my_models").mkdir()
    (root / "my_models" / "__init__.py").write_text("")
    (root / "my_models" / "bam_eps.py").write_text(doc_module_source())
    info = root / "my_models-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: my-models\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text('[coadapt.models]\nbam-eps = my_models.bam_eps\n')
    sys.path.insert(0, str(root))
    registry._ENTRY_POINTS_LOADED = False
    yield root
    sys.path.remove(str(root))
    registry._MODELS.pop("bam-eps", None)
    registry._ENTRY_POINTS_LOADED = False


@pytest.fixture(scope="module")
def sloppy_study():
    eps = jnp.array([0.02, 0.02, 0.3, 0.3, 0.02, 0.3])
    alpha = jnp.array([0.2, 0.7, 0.2, 0.7, 0.5, 0.5])
    params = bam.Params(alpha, eps, jnp.full(6, TASK.preferred_mode, jnp.int32))
    logs, _ = simulate(TASK, fixed_robot(TASK), bam.human_policy(TASK, 3), params, jax.random.PRNGKey(3), 6, 25)
    return logs


def test_bam_is_registered():
    spec = get_model("bam")
    assert "bam" in model_names()
    assert spec.action_probs is bam.action_probs
    logs, _ = simulate(TASK, fixed_robot(TASK), spec.human_policy(TASK, 3), bam.Params.create([0.5]), jax.random.PRNGKey(0), 1)
    assert logs.num_participants == 1


def test_unknown_model_and_unknown_options_are_refused(sloppy_study):
    with pytest.raises(KeyError, match="unknown human model 'nope'"):
        get_model("nope")
    with pytest.raises(TypeError, match=r"no option 'num_chains' \(its options: k, alpha_prior"):
        fit(sloppy_study, TASK, num_chains=2)


def test_entry_point_model_is_listed_and_fitted_from_the_command_line(plugin, sloppy_study, tmp_path, capsys):
    logs_path = tmp_path / "logs.csv"
    write_logs(sloppy_study, logs_path)
    assert main(["models"]) == 0
    assert "bam-eps" in capsys.readouterr().out
    out, js = tmp_path / "post.nc", tmp_path / "summary.json"
    rc = main(["fit", "bam-eps", str(logs_path), "--out", str(out), "--summary", str(js), "--chains", "2",
               "--draws", "300", "--warmup", "300", "--k", "3", "--quiet", "--no-cache"])
    assert rc == 0
    import arviz as az

    post = az.from_netcdf(out)
    assert post.posterior["eps"].dims == ("chain", "draw", "participant")
    assert list(post.posterior["participant"].values) == list(sloppy_study.participant_ids)
    eps_mean = post.posterior["eps"].mean(("chain", "draw")).values
    assert eps_mean[[2, 3, 5]].min() > eps_mean[[0, 1, 4]].max()  # sloppy participants found
    report = json.loads(js.read_text())
    assert f"eps[{sloppy_study.participant_ids[0]}]" in report["parameters"]  # per participant, not one "eps" row
    assert "eps" not in report["parameters"]
    rows = summary(post).index
    assert "eps" not in rows and f"eps[{sloppy_study.participant_ids[5]}]" in rows


def _brute_participant_log_lik(counts, alpha_logpdf, eps_logpdf, eps_values):
    """log ∫∫ p(counts | alpha, eps) p(alpha) p(eps) on a fine midpoint grid (float64, numpy)."""
    a = (np.arange(2000) + 0.5) / 2000
    out = []
    for e_grid, e_logw in zip(eps_values, eps_logpdf):
        lp = np.asarray(bam.class_log_probs(jnp.asarray(a, jnp.float32)[:, None], jnp.float32(e_grid), 2), np.float64)[:, 0]
        ll = np.where(counts[None] > 0, counts[None] * lp[:, None, :], 0.0).sum(-1) + alpha_logpdf(a)[:, None]  # [A, P]
        out.append(np.logaddexp.reduce(ll, axis=0) + np.log(1 / 2000) + e_logw)
    return np.logaddexp.reduce(np.stack(out), axis=0)


def test_bam_log_likelihood_is_the_participant_marginal(sloppy_study):
    """The contract for BAM: at a population draw, alpha_i integrated out under Beta(mean, concentration)."""
    from scipy import stats

    post = fit(sloppy_study, TASK, chains=2, draws=100, warmup=100, progress=False, prior_draws=0)
    counts = post.constant_data["class_counts"].values
    m, c, e = (float(post.posterior[v].values[0, 0]) for v in ("alpha_mean", "alpha_concentration", "eps"))
    exact = _brute_participant_log_lik(counts, lambda a: stats.beta(m * c, (1 - m) * c).logpdf(a), [0.0], [e])
    np.testing.assert_allclose(post.log_likelihood["human_action"].values[0, 0], exact, atol=0.02)


@pytest.mark.slow  # end to end; the second CI step (make test-slow)
def test_doc_model_log_likelihood_is_the_participant_marginal(plugin, sloppy_study):
    """The contract for the docs' model: (alpha_i, eps_i) integrated over their priors."""
    from scipy import stats

    spec = get_model("bam-eps")
    data = spec.features(sloppy_study, TASK, k=3)
    got = np.asarray(spec.log_likelihood(data, {"alpha": jnp.zeros((3, 6))}))
    assert got.shape == (3, 6) and np.allclose(got[0], got[2])
    e = (np.arange(4000) + 0.5) / 4000
    exact = _brute_participant_log_lik(np.asarray(data["counts"]), lambda a: np.zeros_like(a), np.log(1 / 4000)
                                       + stats.beta(1, 19).logpdf(e), e)
    np.testing.assert_allclose(got[0], exact, atol=0.02)
