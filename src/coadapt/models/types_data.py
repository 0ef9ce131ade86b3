"""The demonstrated joint action sequences as token counts, for clustering human types.

A session's joint sequence is ``h_0, r_0, h_1, r_1, ...`` (SPEC section 4; thesis Sec. 5.4):
the human acts, then the robot, at every real step. Each action is a *token*: ids
``0 .. H-1`` are the human's actions and ``H .. H+R-1`` the robot's, so ``V = H + R``.

A human type is a Markov chain over tokens (a start distribution and a ``V x V``
transition matrix), and one type is shared by all of a participant's sessions, so the
sufficient statistics of a participant are the counts of their first tokens and of their
consecutive token pairs, summed over their sessions: `JointCounts`.

Letters: S sessions, T steps (padded), L tokens per sequence (padded), P participants,
H human actions, R robot actions, V = H + R tokens.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from coadapt.errors import InputError


class JointCounts(NamedTuple):
    """Per-participant counts of a Markov chain over tokens.

    Attributes:
      start: float64 ``[P, V]`` how often each token opens one of the participant's sequences.
      transitions: float64 ``[P, V, V]`` ``transitions[p, u, v]`` counts token ``u`` followed
        directly by token ``v`` within one of the participant's sequences.
      sequences: float64 ``[P]`` the participant's non-empty sequences (sessions).
      num_tokens: V (static).
    """

    start: np.ndarray
    transitions: np.ndarray
    sequences: np.ndarray
    num_tokens: int

    @property
    def num_participants(self) -> int:
        return int(self.start.shape[0])


def token_labels(task) -> tuple:
    """The ``V`` token names of ``task``: ``human:<label>`` then ``robot:<label>``.

    Example:
      >>> from coadapt.tasks import table_carrying
      >>> token_labels(table_carrying())
      ('human:cw', 'human:ccw', 'robot:cw', 'robot:ccw')
    """
    return tuple(f"human:{a}" for a in task.human_actions) + tuple(f"robot:{a}" for a in task.robot_actions)


def joint_tokens(sessions, task) -> tuple[np.ndarray, np.ndarray]:
    """Interleave each session's human and robot actions into one token sequence.

    Args:
      sessions: `coadapt.logs.Sessions` of ``task``.
      task: a `coadapt.tasks.Task` (only its action labels are used).

    Returns:
      ``(tokens, mask)``: int32 ``[S, 2T]`` with ``tokens[s, 2t] = h_t`` and
      ``tokens[s, 2t + 1] = H + r_t``, and bool ``[S, 2T]`` true on real steps.

    Raises:
      InputError: the sessions' action vocabularies are not the task's, or an action
        index is out of range on a real step.

    Example:
      >>> from coadapt.logs import sessions_from_arrays
      >>> from coadapt.tasks import table_carrying
      >>> task = table_carrying()
      >>> s = sessions_from_arrays([[4, 5]], [[0, 1]], [[1, 0]], [[True, False]], [0], task)
      >>> tokens, mask = joint_tokens(s, task)
      >>> tokens.tolist(), mask.tolist()
      ([[1, 2, 0, 3]], [[True, True, False, False]])
    """
    num_human = len(task.human_actions)
    _check_vocabulary(sessions, task)
    mask = np.asarray(sessions.mask, dtype=bool)
    human = np.asarray(sessions.human_action)
    robot = np.asarray(sessions.robot_action)
    _check_range(human, mask, num_human, "human_action")
    _check_range(robot, mask, len(task.robot_actions), "robot_action")
    tokens = np.stack([human, num_human + robot], axis=-1).reshape(human.shape[0], -1)
    return tokens.astype(np.int32), np.repeat(mask, 2, axis=1)


def joint_counts(sessions, task) -> JointCounts:
    """Count each participant's first tokens and token pairs over all their sessions.

    Padding is ignored: a pair is counted only when both of its tokens are on real steps
    (the steps of a logged session are contiguous, so these are all the session's pairs).

    Args:
      sessions: `coadapt.logs.Sessions` of ``task``.
      task: a `coadapt.tasks.Task`; ``V = len(task.human_actions) + len(task.robot_actions)``.

    Returns:
      `JointCounts` with one row per participant of ``sessions`` (``P = sessions.num_participants``).

    Example:
      >>> from coadapt.logs import sessions_from_arrays
      >>> from coadapt.tasks import table_carrying
      >>> task = table_carrying()
      >>> s = sessions_from_arrays([[4, 5]], [[0, 1]], [[1, 0]], [[True, True]], [0], task)
      >>> c = joint_counts(s, task)   # tokens 1, 2, 0, 3
      >>> c.start.tolist(), int(c.transitions.sum()), c.transitions[0, 1, 2].item()
      ([[0.0, 1.0, 0.0, 0.0]], 3, 1.0)
    """
    tokens, mask = joint_tokens(sessions, task)
    num_tokens = len(task.human_actions) + len(task.robot_actions)
    return count_tokens(tokens, mask, sessions.participant, sessions.num_participants, num_tokens)


def count_tokens(tokens, mask, participant, num_participants: int, num_tokens: int) -> JointCounts:
    """`JointCounts` of padded token sequences, vectorised (bincounts, no loop over sequences).

    Args:
      tokens: int ``[N, L]`` token ids in ``0 .. V-1`` (anything where padded).
      mask: bool ``[N, L]`` true on real tokens; each row's real tokens should be contiguous.
      participant: int ``[N]`` participant index of each sequence, in ``0 .. P-1``.
      num_participants: P.
      num_tokens: V.

    Returns:
      `JointCounts`; the start token of a sequence is its first real token.

    Example:
      >>> c = count_tokens([[0, 1, 1, 0], [1, 1, 0, 0]], [[1, 1, 1, 0], [1, 1, 0, 0]], [0, 0], 1, 2)
      >>> c.start.tolist(), c.transitions.tolist(), c.sequences.tolist()
      ([[1.0, 1.0]], [[[0.0, 1.0], [0.0, 2.0]]], [2.0])
    """
    tokens = np.asarray(tokens, dtype=np.int64)
    mask = np.asarray(mask, dtype=bool)
    participant = np.asarray(participant, dtype=np.int64)
    if tokens.ndim != 2 or mask.shape != tokens.shape or participant.shape != tokens.shape[:1]:
        raise InputError(f"tokens {tokens.shape}, mask {mask.shape} and participant {participant.shape} "
                         "must be [N, L], [N, L] and [N]")
    _check_range(tokens, mask, num_tokens, "token")
    if participant.size and (participant.min() < 0 or participant.max() >= num_participants):
        raise InputError(f"participant index out of range 0..{num_participants - 1}")
    if tokens.shape[1] == 0:
        tokens, mask = np.zeros((tokens.shape[0], 1), np.int64), np.zeros((tokens.shape[0], 1), bool)
    rows = mask.any(axis=1)
    first = tokens[np.arange(tokens.shape[0]), mask.argmax(axis=1)]
    start = _bincount(participant[rows] * num_tokens + first[rows], num_participants * num_tokens)
    pair = mask[:, :-1] & mask[:, 1:]
    flat = (participant[:, None] * num_tokens + tokens[:, :-1]) * num_tokens + tokens[:, 1:]
    transitions = _bincount(flat[pair], num_participants * num_tokens**2)
    sequences = _bincount(participant[rows], num_participants)
    return JointCounts(start=start.reshape(num_participants, num_tokens),
                       transitions=transitions.reshape(num_participants, num_tokens, num_tokens),
                       sequences=sequences, num_tokens=int(num_tokens))


def _bincount(index: np.ndarray, size: int) -> np.ndarray:
    return np.bincount(index.ravel(), minlength=size).astype(np.float64)


def _check_vocabulary(sessions, task) -> None:
    for field, labels in (("human_action", task.human_actions), ("robot_action", task.robot_actions)):
        logged = tuple(getattr(sessions, f"{field}_labels"))
        if logged != tuple(labels):
            raise InputError(f"sessions' {field} labels {logged} are not task {task.name}'s {tuple(labels)}")


def _check_range(values: np.ndarray, mask: np.ndarray, size: int, what: str) -> None:
    real = values[mask]
    if real.size and (real.min() < 0 or real.max() >= size):
        raise InputError(f"{what} index out of range 0..{size - 1} on a real step")


def take_rows(counts: JointCounts, index) -> JointCounts:
    """The counts of participants ``index`` (an int or int array), in that order.

    Example:
      >>> c = count_tokens([[0, 1], [1, 1]], [[True] * 2] * 2, [0, 1], 2, 2)
      >>> take_rows(c, 1).num_participants
      1
    """
    index = np.atleast_1d(np.asarray(index))
    return JointCounts(counts.start[index], counts.transitions[index], counts.sequences[index], counts.num_tokens)
