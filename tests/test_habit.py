"""The habit/optimal blend: its tables against brute force, its collapsed likelihood against
quadrature by scipy, the fit pipeline's hooks, and the errors it owes its users."""

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import integrate, stats

from coadapt.errors import ImpossibleObservation, InputError
from coadapt.inference import fit
from coadapt.models import habit as hb, habit_hooks, habit_model as hm
from coadapt.tasks import get_task


@pytest.fixture(scope="module")
def task():
    return get_task("recipe")


@pytest.fixture(scope="module")
def study(task):
    return hb.simulate_study(task, jax.random.PRNGKey(3), np.array([0.1, 0.5, 0.9, 0.7]), eps=0.1, solo_sessions=3,
                             joint_sessions=4)


def _brute_q(task):
    """Team Q by plain loops in float64 (the reference `team_q` must match)."""
    x_n, r_n, h_n = task.next_state.shape
    v = np.zeros(x_n)
    for _ in range(2000):
        q = np.zeros((x_n, h_n, r_n))
        for x in range(x_n):
            if task.terminal[x]:
                continue
            for h in range(h_n):
                for r in range(r_n):
                    q[x, h, r] = task.reward[x, r, h] + task.discount * v[task.next_state[x, r, h]]
        v_new = q.max(axis=(1, 2))
        if np.abs(v_new - v).max() < 1e-13:
            break
        v = v_new
    return q


def test_team_q_matches_brute_force_and_the_optimal_start(task):
    q = hb.team_q(task)
    np.testing.assert_allclose(q, _brute_q(task), atol=1e-9)
    best = hb.best_actions(q.max(axis=2), hb.human_valid(task))
    start = [task.human_actions[a] for a in np.flatnonzero(best[task.start_state])]
    # either cup (the robot takes the other) or the spoon (the robot takes a cup) finishes in 4 steps
    assert start == ["reach_cup1", "reach_cup2", "reach_spoon"]
    four_steps = 1 + 1 + 0.95 * (1 + 1) + 0.95**2 * 1 + 0.95**3 * 11
    assert q[task.start_state].max() == pytest.approx(four_steps, abs=1e-9)


def test_eps_optimal_spreads_eps_over_the_valid_actions(task):
    tables = hb.optimal(task)
    p = np.asarray(hb.optimal_probs(tables, eps=0.1))
    valid = hb.human_valid(task)
    np.testing.assert_allclose(p.sum(1), 1.0, atol=1e-6)
    assert (p[~valid] == 0).all()
    x = task.start_state
    n_valid = valid[x].sum()
    np.testing.assert_allclose(p[x, 0], 0.9 / 3 + 0.1 / n_valid, atol=1e-6)   # one of three best actions
    np.testing.assert_allclose(p[x, task.human_actions.index("wait")], 0.1 / n_valid, atol=1e-6)
    boltz = np.asarray(hb.optimal_probs(tables, "boltzmann", beta=2.0))
    q = np.asarray(tables.q_h, np.float64)[x]
    expect = np.where(valid[x], np.exp(2.0 * (q - q.max())), 0.0)
    np.testing.assert_allclose(boltz[x], expect / expect.sum(), atol=1e-5)


def test_habit_is_the_solo_counts_and_uniform_where_unseen(task, study):
    habits = hb.participant_habits(study.sessions, task)
    np.testing.assert_allclose(habits, study.params.habit, atol=1e-6)   # what the simulated people used
    counts = hb.habit_counts(study.sessions, task)
    unseen = counts[0].sum(1) == 0
    valid = hb.human_valid(task)
    np.testing.assert_allclose(habits[0][unseen], (valid / valid.sum(1, keepdims=True))[unseen], atol=1e-6)
    assert counts[:, :, task.human_actions.index("wait")].sum() == 0   # the styles never wait when they can act


def test_joint_sessions_follow_the_blend(task):
    """An eta = 1 person in joint sessions only takes actions of their habit."""
    st = hb.simulate_study(task, jax.random.PRNGKey(0), np.ones(6), solo_sessions=2, joint_sessions=3)
    s = st.sessions
    joint = (np.asarray(s.condition) == "joint")[:, None] & s.mask
    habit = np.asarray(st.params.habit)
    p = habit[s.participant[:, None].repeat(s.mask.shape[1], 1), s.state, s.human_action]
    assert (p[joint] > 0).all()


def _participant_reference(rows, step_row, participant, theta, a, b):
    """log ∫ Beta(u; a, b) Π_t p_t(u) du by adaptive scipy quadrature, in float64."""
    sel = np.asarray(rows.participant)[step_row] == participant
    u_steps = step_row[sel]
    opt = np.asarray(hm.row_optimal(rows, "eps", eps=theta), np.float64)[u_steps]
    d = np.asarray(rows.habit, np.float64)[u_steps]

    def f(u):
        return stats.beta.pdf(u, a, b) * np.prod(u * d + (1 - u) * opt)

    value = integrate.quad(f, 0, 1, limit=200, points=[1e-3, 0.5, 1 - 1e-3], epsabs=0, epsrel=1e-10)[0]
    return np.log(value)


def test_collapsed_participant_likelihood_matches_scipy_quadrature(task, study):
    data = habit_hooks.features(study.sessions, task)
    draws = {"eta_mean": jnp.array([0.3, 0.6]), "eta_concentration": jnp.array([2.0, 8.0]), "eps": jnp.array([0.1, 0.2]),
             "eta": jnp.zeros((2, 4))}
    ll = np.asarray(habit_hooks.log_likelihood(data, draws))
    for d in range(2):
        a, b = float(draws["eta_mean"][d] * draws["eta_concentration"][d]), float((1 - draws["eta_mean"][d]) * draws["eta_concentration"][d])
        for i in range(4):
            ref = _participant_reference(data.rows, data.step_row, i, float(draws["eps"][d]), a, b)
            assert ll[d, i] == pytest.approx(ref, abs=2e-3), (d, i)


def test_step_log_likelihood_sums_to_the_participant_product(task, study):
    data = habit_hooks.features(study.sessions, task)
    eta = jnp.array([[0.2, 0.4, 0.6, 0.8]])
    steps = np.asarray(habit_hooks.step_log_likelihood(data, {"eta": eta, "eps": jnp.array([0.1])}))[0]
    s, t = data.step_session, data.step_t
    x, a = study.sessions.state[s, t], study.sessions.human_action[s, t]
    person = study.sessions.participant[s]
    opt = np.asarray(hb.optimal_probs(hb.optimal(task), eps=0.1))
    p = np.asarray(eta[0])[person] * data.habit[person, x, a] + (1 - np.asarray(eta[0])[person]) * opt[x, a]
    np.testing.assert_allclose(steps, np.log(p), atol=1e-5)


def test_conditional_eta_draws_match_the_quadrature_posterior_mean(task, study):
    data = habit_hooks.features(study.sessions, task)
    num = 4000
    draws = {"eta_mean": jnp.full(num, 0.5), "eta_concentration": jnp.full(num, 2.0), "eps": jnp.full(num, 0.1)}
    eta = np.asarray(habit_hooks.complete(jax.random.PRNGKey(0), data, draws, num)["eta"])
    for i in range(4):
        sel = np.asarray(data.rows.participant)[data.step_row] == i
        u_steps = data.step_row[sel]
        opt = np.asarray(hm.row_optimal(data.rows, "eps", eps=0.1), np.float64)[u_steps]
        d = np.asarray(data.rows.habit, np.float64)[u_steps]
        f = lambda u, k: u**k * stats.beta.pdf(u, 1, 1) * np.prod(u * d + (1 - u) * opt)  # noqa: E731
        mean = integrate.quad(f, 0, 1, args=(1,), limit=200)[0] / integrate.quad(f, 0, 1, args=(0,), limit=200)[0]
        assert eta[:, i].mean() == pytest.approx(mean, abs=4 * eta[:, i].std() / np.sqrt(num) + 2e-3)


def test_collapsed_and_per_step_models_have_the_same_marginal(task, study):
    """Integrating the reference model's explicit eta_i by quadrature gives the collapsed density."""
    from numpyro.infer.util import log_density

    data = habit_hooks.features(study.sessions, task)
    params = {"eta_mean": jnp.array(0.4), "eta_concentration": jnp.array(3.0), "eps": jnp.array(0.15)}
    collapsed, _ = log_density(hm.habit_rows, (data.rows,), dict(num_participants=4, nodes=data.nodes), params)
    grid = np.linspace(1e-6, 1 - 1e-6, 20001)
    half = jnp.full(4, 0.5)
    step_lp = lambda eta: log_density(hm.habit_steps, (data.rows, data.step_row), dict(num_participants=4),  # noqa: E731
                                      {**params, "eta": eta})[0]
    lp_half = float(step_lp(half))
    # eta_i's factor of the joint density, relative to eta_i = 1/2, integrated over eta_i; the
    # product over i times the density at eta = 1/2 is the collapsed (eta integrated out) one
    total = lp_half
    for i in range(4):
        lps = np.asarray(jax.vmap(lambda u: step_lp(half.at[i].set(u)))(jnp.asarray(grid, jnp.float32)), np.float64)
        top = lps.max()
        total += np.log(np.trapezoid(np.exp(lps - top), grid)) + top - lp_half
    assert float(collapsed) == pytest.approx(total, abs=5e-3)


def test_exact_fit_with_uniform_prior_and_eps_fixed(task, study):
    post = fit(study.sessions, task, model="habit", eta_prior="uniform", eps=0.1, progress=False, draws=500, chains=2)
    assert post.posterior.attrs["method"] == "exact"
    assert post.posterior["eta"].dims == ("chain", "draw", "participant")
    assert list(post.posterior["participant"].values) == list(study.sessions.participant_ids)
    assert post.constant_data["habit"].dims == ("participant", "state", "human_action_code")
    assert post.log_likelihood["human_action"].shape == (2, 500, 4)


def test_eps_zero_makes_an_unhabitual_suboptimal_action_impossible(task, study):
    s = study.sessions
    joint = np.flatnonzero(np.asarray(s.condition) == "joint")[0]
    habits = hb.participant_habits(s, task)
    best = np.asarray(hb.optimal(task).best)
    x = int(s.state[joint, 0])
    person = int(s.participant[joint])
    valid = hb.human_valid(task)[x]
    bad = [a for a in range(len(task.human_actions)) if valid[a] and habits[person, x, a] == 0 and best[x, a] == 0]
    assert bad, "the test needs an action that is valid, never habitual and not optimal at the first joint state"
    human = s.human_action.copy()
    human[joint, 0] = bad[0]
    broken = s._replace(human_action=human)
    with pytest.raises(ImpossibleObservation, match=f"session {s.session_ids[joint]} step 0"):
        fit(broken, task, model="habit", eps=0.0, eta_prior="uniform", progress=False, draws=10, chains=1)


def test_logs_without_joint_sessions_are_refused_and_missing_solo_warns(task, study):
    s = study.sessions
    with pytest.raises(InputError, match="no joint session"):
        habit_hooks.features(s._replace(condition=np.full(s.num_sessions, "solo")), task)
    only_joint = s._replace(condition=np.full(s.num_sessions, "joint"))
    with pytest.warns(UserWarning, match="no solo session"):
        habit_hooks.features(only_joint, task)
    with pytest.raises(InputError, match="Boltzmann"):
        habit_hooks.features(s, task, rationality="eps", beta=2.0)


def test_cli_fit_habit_writes_eta_by_participant(task, study, tmp_path, capsys):
    import arviz as az

    from coadapt.cli import main
    from coadapt.logs import write_logs

    logs = tmp_path / "logs.csv"
    write_logs(study.sessions, str(logs))
    out = tmp_path / "post.nc"
    rc = main(["fit", "habit", str(logs), "--task", "recipe", "--out", str(out), "--eta-prior", "uniform", "--eps", "0.1",
               "--chains", "2", "--draws", "100", "--quiet"])
    assert rc == 0
    post = az.from_netcdf(str(out))
    assert post.posterior["eta"].dims == ("chain", "draw", "participant")
    assert list(post.posterior["participant"].values) == list(study.sessions.participant_ids)
    assert "human_action" in post.log_likelihood
    assert post.posterior.attrs["model"] == "habit" and post.posterior.attrs["task"] == "recipe"
    assert main(["fit", "habit", str(logs), "--task", "recipe", "--out", str(tmp_path / "x.nc"), "--eps", "2"]) == 2
    assert "eps" in capsys.readouterr().err
    assert not (tmp_path / "x.nc").exists()
