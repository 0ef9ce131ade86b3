"""`Sessions`: logged sessions as padded integer arrays with a mask.

Letters: S sessions, T steps (padded to the longest session), P participants.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class Sessions(NamedTuple):
    """Session logs of one task in array form (SPEC section 1).

    Attributes:
      state: int32 ``[S, T]`` state index before each step (0 where padded).
      robot_action: int32 ``[S, T]`` robot action index.
      human_action: int32 ``[S, T]`` human action index.
      mask: bool ``[S, T]`` True on real steps, False on padding.
      participant: int32 ``[S]`` participant index of each session.
      session_ids: str ``[S]`` session ids, sorted.
      participant_ids: str ``[P]`` participant ids, sorted.
      state_labels, robot_action_labels, human_action_labels: the vocabularies.
      condition: str ``[S]`` the optional ``condition`` column ("" when absent).
      round: int32 ``[S]`` the optional ``round`` column (-1 when absent).
    """

    state: np.ndarray
    robot_action: np.ndarray
    human_action: np.ndarray
    mask: np.ndarray
    participant: np.ndarray
    session_ids: np.ndarray
    participant_ids: np.ndarray
    state_labels: tuple
    robot_action_labels: tuple
    human_action_labels: tuple
    condition: np.ndarray
    round: np.ndarray

    @property
    def num_sessions(self) -> int:
        return int(self.state.shape[0])

    @property
    def num_participants(self) -> int:
        return len(self.participant_ids)

    @property
    def lengths(self) -> np.ndarray:
        """int ``[S]`` number of real steps of each session."""
        return self.mask.sum(axis=1)


def sessions_from_arrays(
    state,
    robot_action,
    human_action,
    mask,
    participant,
    task,
    session_ids=None,
    participant_ids=None,
    condition=None,
    round=None,
) -> Sessions:
    """Wrap simulated arrays as `Sessions`, naming sessions and participants.

    Default ids are zero-padded (``p0001``, ``p0001-s02``) so that sorting them as
    strings keeps the numeric order.
    """
    state = np.asarray(state, dtype=np.int32)
    num_sessions = state.shape[0]
    participant = np.asarray(participant, dtype=np.int32)
    num_participants = int(participant.max()) + 1 if num_sessions else 0
    width = max(4, len(str(num_participants)))
    if participant_ids is None:
        participant_ids = np.array([f"p{i:0{width}d}" for i in range(num_participants)])
    if session_ids is None:
        per = np.zeros(num_participants, dtype=int)
        ids = []
        for p in participant:
            per[p] += 1
            ids.append(f"{participant_ids[p]}-s{per[p]:02d}")
        session_ids = np.array(ids)
    return Sessions(
        state=state,
        robot_action=np.asarray(robot_action, dtype=np.int32),
        human_action=np.asarray(human_action, dtype=np.int32),
        mask=np.asarray(mask, dtype=bool),
        participant=participant,
        session_ids=np.asarray(session_ids),
        participant_ids=np.asarray(participant_ids),
        state_labels=tuple(task.state_labels),
        robot_action_labels=tuple(task.robot_actions),
        human_action_labels=tuple(task.human_actions),
        condition=np.asarray(condition if condition is not None else [""] * num_sessions),
        round=np.asarray(round if round is not None else [-1] * num_sessions, dtype=np.int32),
    )


def take_participants(sessions: Sessions, people) -> Sessions:
    """The sessions of ``people`` (participant indices), renumbered ``0 .. len(people) - 1`` in that order.

    Example:
      >>> from coadapt.tasks import table_carrying
      >>> task = table_carrying()
      >>> s = sessions_from_arrays([[4], [5], [6]], [[0], [0], [0]], [[1], [0], [0]], [[True]] * 3, [0, 1, 2], task)
      >>> one = take_participants(s, [2])
      >>> one.num_participants, one.state.tolist()
      (1, [[6]])
    """
    people = np.asarray(people, np.int64)
    keep = np.isin(np.asarray(sessions.participant), people)
    renumber = np.full(sessions.num_participants, -1, np.int64)
    renumber[people] = np.arange(len(people))
    return sessions._replace(
        state=sessions.state[keep], robot_action=sessions.robot_action[keep], human_action=sessions.human_action[keep],
        mask=sessions.mask[keep], participant=renumber[np.asarray(sessions.participant)[keep]].astype(np.int32),
        session_ids=sessions.session_ids[keep], participant_ids=np.asarray(sessions.participant_ids)[people],
        condition=np.asarray(sessions.condition)[keep], round=np.asarray(sessions.round)[keep])
