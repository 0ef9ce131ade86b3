"""Human types through the shared pipeline: fit, selection over K, a new user's type, the type-MOMDP."""

import json
import subprocess
import sys
import warnings

import arviz as az
import jax
import numpy as np
import pytest

from coadapt.errors import CriterionWarning
from coadapt.inference import fit, fit_selected
from coadapt.inference.runners import num_programs
from coadapt.models import types_mixture
from coadapt.models.types_data import joint_counts
from coadapt.models.types_policy import human_probs
from coadapt.planning import evaluate_policy, qmdp_policy, solution_policy, solve
from coadapt.planning.policy import belief_update
from coadapt.planning.types_momdp import chains_from_posterior, type_momdp
from coadapt.tasks import decision_steps, decisions, expert_rewards, get_task, simulate_demonstrations

TASK = get_task("place-and-drill")


@pytest.fixture(scope="module")
def study():
    logs, truth = simulate_demonstrations(TASK, ["efficient", "safe"] * 9, jax.random.PRNGKey(11), 3, deviation=0.05)
    return logs, truth


def _accuracy(probs, truth_types):
    """Share right after matching each fitted type to the true type most of its members have."""
    assigned = np.argmax(probs, axis=1)
    right = 0
    for k in np.unique(assigned):
        members = truth_types[assigned == k]
        right += np.bincount(members).max()
    return right / len(truth_types)


def test_nuts_fit_assigns_every_participant_and_stores_arviz_groups(study):
    logs, truth = study
    post = fit(logs, TASK, "types", num_types=2, chains=2, draws=300, warmup=300, seed=1, progress=False)
    tp = post.posterior["type_probs"]
    assert tp.dims == ("chain", "draw", "participant", "type")
    assert list(post.posterior["participant"].values) == list(logs.participant_ids)
    assert post.posterior["transition"].dims == ("chain", "draw", "type", "token", "next_token")
    assert _accuracy(tp.mean(("chain", "draw")).values, truth.type) == 1.0
    assert post.log_likelihood["demonstrations"].dims == ("chain", "draw", "participant")
    assert np.allclose(post.posterior["weights"].sum("type"), 1, atol=1e-5)
    assert int(post.sample_stats["diverging"].sum()) == 0
    assert post.observed_data["transition_counts"].sum() == logs.mask.sum() * 2 - logs.num_sessions
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # Pareto k of a few influential participants (18 in all)
        loo = az.loo(post)
    assert np.isfinite(loo["elpd_loo"])


@pytest.mark.slow  # end to end; the second CI step (make test-slow)
def test_type_slots_leave_the_posterior_unchanged(study):
    logs, _ = study
    kw = dict(method="svi", svi_steps=1500, draws=1000, seed=2, progress=False)
    plain = fit(logs, TASK, "types", num_types=2, **kw)
    padded = fit(logs, TASK, "types", num_types=2, type_slots=4, **kw)
    assert padded.posterior["weights"].sizes["type"] == 2
    for name in ("weights", "type_probs"):
        a = plain.posterior[name].mean(("chain", "draw")).values
        b = padded.posterior[name].mean(("chain", "draw")).values
        assert np.abs(a - b).max() < 0.06, name


@pytest.mark.slow  # end to end; the second CI step (make test-slow)
def test_selection_over_k_compiles_one_sampler_and_picks_two(study):
    logs, _ = study
    before = num_programs()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CriterionWarning)  # 18 participants: a Pareto k may pass 0.7
        sel = fit_selected(logs, TASK, "types", k_max=3, method="svi", svi_steps=1500, draws=1000, seed=3, progress=False)
    assert num_programs() - before <= 1
    assert sel.chosen == 2 and sorted(sel.criterion()) == ["1", "2", "3"]
    assert sel.table.loc[1, "elpd_loo"] < sel.table.loc[2, "elpd_loo"] - 20
    attrs = sel.best.posterior.attrs
    assert attrs["selected_over"] == "num_types" and list(attrs["criterion_keys"]) == [1, 2, 3]
    one = sel.fits[1].posterior
    assert one["weights"].sizes["type"] == 1 and np.allclose(one["weights"], 1)


def test_new_user_types_integrate_over_the_draws(study):
    logs, truth = study
    rng = np.random.default_rng(0)
    d, k, v = 50, 2, 8
    draws = {"weights": rng.dirichlet(np.ones(k), d), "start": rng.dirichlet(np.ones(v), (d, k)),
             "transition": rng.dirichlet(np.ones(v), (d, k, v))}
    counts = joint_counts(logs, TASK)
    probs, ess = types_mixture.new_user_types(counts, {n: jax.numpy.asarray(x) for n, x in draws.items()})
    for i in (0, 1, 7):  # brute force, float64: sum_d w_k p(y | k, theta_d) / sum_d p(y | theta_d)
        joint = np.zeros((d, k))
        for j in range(d):
            for t in range(k):
                ll = (counts.start[i] * np.log(draws["start"][j, t])).sum()
                ll += (counts.transitions[i] * np.log(draws["transition"][j, t])).sum()
                joint[j, t] = np.log(draws["weights"][j, t]) + ll
        m = joint.max()
        expect = np.exp(joint - m).sum(0) / np.exp(joint - m).sum()
        assert np.allclose(probs[i], expect, atol=1e-4)
        iw = np.exp(joint - m).sum(1)
        iw /= iw.sum()
        assert np.isclose(ess[i], 1 / (iw**2).sum(), rtol=1e-3)


@pytest.mark.slow  # end to end; the second CI step (make test-slow)
def test_cli_fit_types_writes_spec_summary(tmp_path):
    env = {"COADAPT_CACHE_DIR": "off", "PATH": "/usr/bin:/bin"}
    run = lambda *a: subprocess.run([sys.executable, "-m", "coadapt.cli", *a], capture_output=True, text=True,  # noqa: E731
                                    cwd=tmp_path, env=env, timeout=900)
    out = run("simulate", "--task", "place-and-drill", "--participants", "12", "--sessions", "3", "--out", "d.csv",
              "--truth", "t.json", "--seed", "4")
    assert out.returncode == 0, out.stderr
    out = run("fit", "types", "d.csv", "--task", "place-and-drill", "--out", "types.nc", "--summary", "types.json",
              "--k-max", "2", "--method", "svi", "--svi-steps", "1500", "--draws", "500", "--quiet")
    assert out.returncode == 0, out.stderr
    summary = json.loads((tmp_path / "types.json").read_text())
    assert set(summary) == {"n_types", "participants", "criterion"}
    assert summary["n_types"] == 2 and set(summary["criterion"]) == {"1", "2"}
    truth = json.loads((tmp_path / "t.json").read_text())["type"]
    assert set(summary["participants"]) == set(truth)
    by_type = {}
    for pid, entry in summary["participants"].items():
        assert np.isclose(sum(entry["probs"]), 1) and entry["type"] == int(np.argmax(entry["probs"]))
        by_type.setdefault(truth[pid], set()).add(entry["type"])
    assert all(len(v) == 1 for v in by_type.values()) and by_type["efficient"] != by_type["safe"]
    post = az.from_netcdf(tmp_path / "types.nc")
    assert post.posterior.attrs["model"] == "types" and "type_probs" in post.posterior
    bad = run("fit", "types", "d.csv", "--task", "place-and-drill", "--out", "x.nc", "--num-types", "2", "--k-max", "2")
    assert bad.returncode == 2 and "--k-max" in bad.stderr and not (tmp_path / "x.nc").exists()


@pytest.fixture(scope="module")
def momdp_parts(study):
    logs, truth = study
    post = fit(logs, TASK, "types", num_types=2, method="svi", svi_steps=1500, draws=1000, seed=5, progress=False)
    start, transition, _ = chains_from_posterior(post)
    probs = post.posterior["type_probs"].mean(("chain", "draw")).values
    efficient = int(np.bincount(np.argmax(probs, 1)[truth.type == 0], minlength=2).argmax())
    order = [efficient, 1 - efficient]  # type 0 = efficient, as the expert's rewards
    return start[order], transition[order]


def test_type_momdp_belief_is_bayes_on_the_chains(momdp_parts, study):
    logs, _ = study
    start, transition = momdp_parts
    d = decisions(TASK)
    m = type_momdp(TASK, start, transition, expert_rewards(d), [0.5, 0.5])
    probs = np.asarray(human_probs(d, start, transition), np.float64)
    z, r, h, mask = decision_steps(d, logs)
    for s in (0, 1, 5):
        log_b = np.log([0.5, 0.5])
        brute = np.log([0.5, 0.5])
        for t in np.flatnonzero(mask[s]):
            log_b = np.asarray(belief_update(m, jax.numpy.asarray(log_b, jax.numpy.float32), z[s, t], r[s, t], h[s, t], 0))
            brute = brute + np.log(probs[:, z[s, t], r[s, t], h[s, t]])
            brute -= np.logaddexp.reduce(brute)
        assert np.allclose(np.exp(log_b), np.exp(brute), atol=1e-4)


@pytest.mark.slow  # end to end; the second CI step (make test-slow)
def test_belief_planning_beats_qmdp_when_the_type_is_uncertain(momdp_parts):
    start, transition = momdp_parts
    m = type_momdp(TASK, start, transition, expert_rewards(decisions(TASK)), [0.5, 0.5])
    sol = solve(m, progress=False)
    key = jax.random.PRNGKey(0)
    planned = evaluate_policy(m, solution_policy(sol, m), key, 20000)
    qmdp = evaluate_policy(m, qmdp_policy(m), key, 20000)
    assert planned.ci95[0] > qmdp.ci95[1], (planned, qmdp)
    assert sol.lower_bound - 0.1 <= planned.mean <= sol.upper_bound + 0.1


def test_prior_hook_draws_the_models_dirichlets(study):
    from coadapt.models import types_hooks

    logs, _ = study
    data = types_hooks.features(logs, TASK, num_types=3)
    draws = types_hooks.prior(jax.random.PRNGKey(0), data, 20_000, num_types=3, concentration=2.0,
                              weight_concentration=0.5)
    v = data.counts.num_tokens
    assert draws["weights"].shape == (20_000, 3) and draws["transition"].shape == (20_000, 3, v, v)
    # Dirichlet(a 1_n): mean 1/n, variance (n - 1) / (n^2 (n a + 1))
    np.testing.assert_allclose(draws["weights"].mean(0), 1 / 3, atol=0.01)
    np.testing.assert_allclose(draws["weights"][:, 0].var(), 2 / (9 * 2.5), rtol=0.05)
    np.testing.assert_allclose(draws["start"][..., 0].var(), (v - 1) / (v * v * (2 * v + 1)), rtol=0.05)
    same = types_hooks.prior(jax.random.PRNGKey(0), data, 5, num_types=3)
    again = types_hooks.prior(jax.random.PRNGKey(0), data, 5, num_types=3)
    np.testing.assert_array_equal(same["transition"], again["transition"])
