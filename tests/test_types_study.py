"""The accuracy study's diagnostics (`coadapt.studies.types`)."""

import numpy as np

from coadapt.models.types_data import count_tokens
from coadapt.studies.types import calibration, split_log_odds


def _clear_counts():
    # participants 0-2 repeat token 0, participants 3-5 token 1: two obvious types
    tokens = [[0] * 6] * 3 + [[1] * 6] * 3
    return count_tokens(tokens, [[True] * 6] * 6, list(range(6)), 6, 2)


def test_split_log_odds_is_zero_for_the_truth_under_any_labels():
    truth = np.array([0, 0, 0, 1, 1, 1])
    probs = np.eye(2)[1 - truth] * 0.9 + 0.05  # the truth with the labels swapped
    assert split_log_odds(_clear_counts(), probs, truth) == 0.0


def test_split_log_odds_is_negative_for_a_worse_split_and_none_for_one_type():
    truth = np.array([0, 0, 0, 1, 1, 1])
    wrong = np.eye(2)[[0, 1, 0, 1, 0, 1]]
    assert split_log_odds(_clear_counts(), wrong, truth) < -5
    assert split_log_odds(_clear_counts(), np.ones((6, 1)), truth) is None


def test_calibration_bins_share_right():
    bins = calibration([0.55, 0.58, 0.95, 0.97], [True, False, True, True])
    assert [b["n"] for b in bins] == [2, 2] and [b["share_right"] for b in bins] == [0.5, 1.0]
