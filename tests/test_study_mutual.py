"""Study 2 of the BAM paper in simulation (SPEC section 9, `mutual-adaptation`): directions with intervals apart."""

import json

import numpy as np
import pytest

from coadapt.errors import InputError
from coadapt.studies import mutual_adaptation as ma

ROBOTS = {"fixed", "mutual-adaptation", "cross-training"}


@pytest.fixture(scope="module")
def study():
    return ma.mutual_adaptation_study(participants=120, never_adapting=30, seed=1)


def test_json_is_spec_9(study):
    assert set(study["robots"]) == ROBOTS
    assert study["paper"] == {"fixed": 1.0, "mutual-adaptation": 0.57, "cross-training": 0.26}
    for cell in study["robots"].values():
        assert {"goal1_share", "ci95", "n"} <= set(cell)
        lo, hi = cell["ci95"]
        assert cell["n"] == 120 and 0.0 <= lo <= cell["goal1_share"] <= hi <= 1.0


def test_json_has_no_nan_or_infinity(study):
    json.dumps(study, allow_nan=False)   # raises ValueError on NaN or inf, which JSON cannot hold


def test_without_never_adapting_people_the_trust_proxy_is_null_not_nan(key):
    from coadapt.models import bam
    from coadapt.tasks import table_carrying

    task = table_carrying(max_steps=30)
    people = bam.Params.create(np.ones(4), eps=0.0, preferred_mode=task.preferred_mode)
    rounds = ma._fixed(task, bam.human_policy(task), people, [key, key])
    trust = ma._summary(task, rounds, 4, seed=0)["never_adapting"]   # all 4 are counted participants
    assert trust == {"n": 0, "goal2_share": None, "disagree_share": {"mean": None, "ci95": None},
                     "final_round_disagree_share": {"mean": None, "ci95": None}}
    json.dumps(trust, allow_nan=False)


def test_the_study_without_never_adapting_people_is_valid_json():
    # 150 + 0 people: the fixture's 120 + 30, so the compiled programs are reused
    out = ma.mutual_adaptation_study(participants=150, never_adapting=0, seed=1)
    json.dumps(out, allow_nan=False)
    for cell in out["robots"].values():
        assert cell["never_adapting"]["n"] == 0 and cell["never_adapting"]["goal2_share"] is None
        assert cell["n"] == 150


def test_mutual_adaptation_leads_more_people_to_goal1_than_cross_training(study):
    mutual, cross = study["robots"]["mutual-adaptation"], study["robots"]["cross-training"]
    assert mutual["ci95"][0] > cross["ci95"][1], (mutual, cross)


def test_fixed_gets_nearly_everyone_to_goal1_within_the_step_limit(study):
    fixed = study["robots"]["fixed"]
    assert fixed["goal1_share"] >= 0.97
    assert fixed["cut_off"] == 0 and fixed["longest_round"] < study["settings"]["max_steps"]
    for cell in study["robots"].values():   # nobody is stuck for good with any robot
        assert cell["cut_off"] == 0


def test_mutual_adaptation_complies_with_people_who_never_adapt(study):
    mutual, fixed = study["robots"]["mutual-adaptation"], study["robots"]["fixed"]
    assert mutual["never_adapting"]["goal2_share"] >= 0.9
    assert fixed["never_adapting"]["goal2_share"] == 0.0   # the Fixed robot never lets them finish their way
    assert mutual["never_adapting"]["disagree_share"]["ci95"][1] < fixed["never_adapting"]["disagree_share"]["ci95"][0]


def test_a_short_step_limit_is_reported_as_cut_off(key):
    from coadapt.models import bam
    from coadapt.tasks import table_carrying

    task = table_carrying(max_steps=5)   # 6 moves are needed to reach Goal 1 from the start
    people = bam.Params.create(np.ones(4), eps=0.0, preferred_mode=task.preferred_mode)
    rounds = ma._fixed(task, bam.human_policy(task), people, [key, key])
    assert ma._summary(task, rounds, 4, seed=0)["cut_off"] == 4


def test_a_demonstration_counts_each_state_and_action_once():
    state = np.array([4, 4, 4, 3, 4, 0])
    action = np.array([1, 1, 0, 1, 1, 0])
    mask = np.array([True] * 5 + [False])
    assert ma._first_showings(state, action, mask).tolist() == [True, False, True, True, False, False]


@pytest.mark.parametrize("kwargs, words", [
    ({"participants": 0}, "participants"), ({"never_adapting": -1}, "never_adapting"), ({"eps": 1.5}, "eps"),
    ({"alpha_dist": "gauss:1"}, "alpha-dist"), ({"max_steps": 2.5}, "max_steps"),
])
def test_bad_input_is_refused(kwargs, words):
    with pytest.raises(InputError, match=words):
        ma.mutual_adaptation_study(**kwargs)


@pytest.mark.slow
def test_the_default_study():
    out = ma.mutual_adaptation_study()
    robots = out["robots"]
    assert robots["mutual-adaptation"]["ci95"][0] > robots["cross-training"]["ci95"][1]
    assert robots["fixed"]["goal1_share"] >= 0.97 and robots["fixed"]["cut_off"] == 0
