"""The classic POMDP benchmarks as MOMDP builders: RockSample(n, k) and Tag.

Written from the published definitions, so that tests and benchmarks need nobody's files.

**RockSample(n, k)** (Smith & Simmons 2004): a rover on an ``n x n`` grid with ``k`` rocks at
known cells, each good or bad (uniform prior). Observed: the rover's cell (and an absorbing
exit); hidden: the ``2^k`` rock values (bit ``i`` set: rock ``i`` good). Actions: north,
east, south, west, sample, check_1 .. check_k. Moving east off the grid exits (+10, then
nothing); a move off another edge or a sample where there is no rock leaves everything as
it is (reward 0: such a step only delays, and every value here is positive, so the optimum
is the same as with a penalty); sampling a rock gives +10 if it is good, -10 if bad, and
leaves it bad. Checking rock ``i`` from distance ``d`` reports its value correctly with
probability ``(1 + 2^(-d / d0)) / 2`` (``d0`` the half-efficiency distance, 20 in the
standard instances). Discount 0.95. RockSample(7, 8) uses the standard layout (rocks and
start as in the APPL/POMCP instance); other sizes take a layout drawn with a fixed seed.

**Tag** (Pineau, Gordon & Thrun 2003): a robot and an opponent on the 29 open cells of a
10 x 5 map (two full rows and a 3 x 3 block above columns 5-7). Observed: the robot's cell
(and "tagged", absorbing); hidden: the opponent's cell. Actions: north, south, east, west
(-1 each; into a wall: no move) and tag (+10 and the end if both share a cell, else -10).
The opponent moves away from the robot's current cell: with probability 0.4 along each
axis (away; both ways at 0.2 when level on that axis), staying where a move would hit a
wall, and otherwise (0.2) stays. The robot sees the opponent only when they share a cell.
Discount 0.95. The published problem starts both at uniformly random cells; a MOMDP has
one start state, so `tag_momdp` takes the robot's start cell (`tag_start_weights` gives the
uniform one for `coadapt.planning.point_based`'s ``start_weights``).

Letters: X observed states, Y hidden values, A actions, K branches, O observations.
"""

from __future__ import annotations

from typing import Optional, Sequence

import jax.numpy as jnp
import numpy as np

from coadapt.planning.momdp import MOMDP

ROCKSAMPLE_7_8 = ((2, 0), (0, 1), (3, 1), (6, 3), (2, 4), (3, 4), (5, 5), (1, 6))  # (column, row) of each rock
ROCKSAMPLE_7_8_START = (0, 3)
_MOVES = {"north": (0, 1), "east": (1, 0), "south": (0, -1), "west": (-1, 0)}


def _rock_layout(n: int, k: int, seed: int = 0):
    if (n, k) == (7, 8):
        return ROCKSAMPLE_7_8, ROCKSAMPLE_7_8_START
    rng = np.random.default_rng(seed)
    cells = rng.choice(n * n, size=k, replace=False)
    return tuple((int(c % n), int(c // n)) for c in cells), (0, n // 2)


def rocksample_momdp(n: int = 7, k: int = 8, *, rocks: Optional[Sequence] = None, start: Optional[tuple] = None,
                     half_efficiency: float = 20.0, discount: float = 0.95) -> MOMDP:
    """RockSample(n, k) as a MOMDP (see the module docstring).

    Observed state ``x = row * n + column`` for the ``n * n`` cells, ``x = n * n`` the exit;
    hidden value ``y`` the rocks' bits; observations none, good, bad.

    Args:
      n: grid size.
      k: number of rocks.
      rocks: ``k`` ``(column, row)`` cells (default: the standard (7, 8) layout, else drawn with seed 0).
      start: the rover's ``(column, row)`` (default: the layout's).
      half_efficiency: ``d0`` of the sensor.
      discount: the discount.

    Example:
      >>> m = rocksample_momdp(4, 2, rocks=[(1, 1), (2, 3)], start=(0, 1))
      >>> m.num_states, m.num_hidden, m.num_actions, m.num_observations
      (17, 4, 7, 3)
    """
    layout, default_start = _rock_layout(n, k)
    rocks = tuple(tuple(r) for r in (layout if rocks is None else rocks))
    start = default_start if start is None else tuple(start)
    if len(rocks) != k or len(set(rocks)) != k or not all(0 <= c < n and 0 <= r < n for c, r in rocks):
        raise ValueError(f"rocksample_momdp: need {k} distinct rock cells inside the {n} x {n} grid, got {rocks}")
    num_x, num_y, num_a = n * n + 1, 2**k, 5 + k
    exit_state = n * n
    bits = (np.arange(num_y)[:, None] >> np.arange(k)[None, :]) & 1  # [Y, k] 1: good
    succ = np.zeros((num_x, num_a, 1), np.int32)
    reward = np.zeros((num_x, num_a, num_y))
    trans = np.broadcast_to(np.eye(num_y, dtype=np.float32), (num_x, num_a, 1, num_y, num_y)).copy()
    obs = np.zeros((num_x, num_a, num_y, 3), np.float32)
    obs[..., 0] = 1.0  # "none" unless checking
    rock_at = {cell: i for i, cell in enumerate(rocks)}
    for col in range(n):
        for row in range(n):
            x = row * n + col
            succ[x] = x
            for a, (dc, dr) in enumerate(_MOVES.values()):
                c, r = col + dc, row + dr
                if c >= n:
                    succ[x, a] = exit_state
                    reward[x, a] = 10.0
                elif 0 <= c and 0 <= r < n:
                    succ[x, a] = r * n + c
            i = rock_at.get((col, row))
            if i is not None:  # sample: +10 / -10, and the rock is bad afterwards
                reward[x, 4] = np.where(bits[:, i] == 1, 10.0, -10.0)
                trans[x, 4, 0] = 0.0
                trans[x, 4, 0, np.arange(num_y), np.arange(num_y) & ~(1 << i)] = 1.0
            for i, (rc, rr) in enumerate(rocks):
                eff = 0.5 * (1.0 + 2.0 ** (-np.hypot(col - rc, row - rr) / half_efficiency))
                good = bits[:, i] == 1
                obs[x, 5 + i, :, 0] = 0.0
                obs[x, 5 + i, :, 1] = np.where(good, eff, 1 - eff)
                obs[x, 5 + i, :, 2] = np.where(good, 1 - eff, eff)
    succ[exit_state] = exit_state
    terminal = np.zeros(num_x, bool)
    terminal[exit_state] = True
    names = [f"r{row}c{col}" for row in range(n) for col in range(n)] + ["exit"]
    return MOMDP(
        successor=jnp.asarray(succ), branch_prob=jnp.ones((num_x, num_a, 1, num_y), jnp.float32),
        observation=jnp.asarray(obs), reward=jnp.asarray(reward, jnp.float32), terminal=jnp.asarray(terminal),
        discount=jnp.asarray(discount, jnp.float32), initial_state=jnp.asarray(start[1] * n + start[0], jnp.int32),
        initial_belief=jnp.full((num_y,), 1.0 / num_y, jnp.float32), hidden_transition=jnp.asarray(trans),
        state_labels=tuple(names), action_labels=tuple(_MOVES) + ("sample",) + tuple(f"check{i}" for i in range(k)),
        hidden_labels=tuple("".join("G" if b else "B" for b in row) for row in bits), observation_labels=("none", "good", "bad"),
    )


TAG_MAP = ("xxxxxoooxx", "xxxxxoooxx", "xxxxxoooxx", "oooooooooo", "oooooooooo")  # 'o' open, rows from the top


def tag_cells():
    """The open cells of the Tag map as ``(row, column)``, row-major from the top (29 of them)."""
    return [(r, c) for r, line in enumerate(TAG_MAP) for c, ch in enumerate(line) if ch == "o"]


def _opponent_moves(cells, index):
    """``[R, Y, Y']`` the opponent's move from each cell, given the robot's cell ``R``."""
    num = len(cells)
    move = lambda y, dr, dc: index.get((cells[y][0] + dr, cells[y][1] + dc), y)  # into a wall: stays
    out = np.zeros((num, num, num))
    for robot, (rr, rc) in enumerate(cells):
        for y, (orow, ocol) in enumerate(cells):
            out[robot, y, y] += 0.2
            for axis_r, axis_o, (neg, pos) in ((rc, ocol, ((0, -1), (0, 1))), (rr, orow, ((-1, 0), (1, 0)))):
                ways = [pos] if axis_r < axis_o else [neg] if axis_r > axis_o else [neg, pos]
                for dr, dc in ways:
                    out[robot, y, move(y, dr, dc)] += 0.4 / len(ways)
    return out


def tag_momdp(start: int = 0, discount: float = 0.95) -> MOMDP:
    """Tag (Pineau et al. 2003) as a MOMDP (see the module docstring).

    Observed state ``x`` the robot's cell (`tag_cells` order; ``x = 29`` tagged), hidden
    value the opponent's cell, actions north, south, east, west, tag; branches of tag:
    caught (to "tagged") or missed; observations unseen, seen.

    Args:
      start: the robot's start cell (index into `tag_cells`); the opponent's is uniform.
      discount: the discount.

    Example:
      >>> m = tag_momdp()
      >>> m.num_states, m.num_hidden, m.num_actions, m.num_branches, m.num_observations
      (30, 29, 5, 2, 2)
    """
    cells = tag_cells()
    index = {c: i for i, c in enumerate(cells)}
    num_y = len(cells)
    num_x, num_a, tagged = num_y + 1, 5, num_y
    moves = {"north": (-1, 0), "south": (1, 0), "east": (0, 1), "west": (0, -1)}
    opp = _opponent_moves(cells, index)  # [R, Y, Y']
    succ = np.full((num_x, num_a, 2), tagged, np.int32)
    bp = np.zeros((num_x, num_a, 2, num_y))
    trans = np.broadcast_to(np.eye(num_y), (num_x, num_a, 2, num_y, num_y)).copy()
    reward = np.zeros((num_x, num_a, num_y))
    for x, (r, c) in enumerate(cells):
        for a, (dr, dc) in enumerate(moves.values()):
            succ[x, a] = index.get((r + dr, c + dc), x)
            bp[x, a, 0] = 1.0
            trans[x, a, 0] = opp[x]
            reward[x, a] = -1.0
        here = np.arange(num_y) == x
        succ[x, 4] = (tagged, x)
        bp[x, 4, 0], bp[x, 4, 1] = here, ~here
        trans[x, 4, 1] = opp[x]
        reward[x, 4] = np.where(here, 10.0, -10.0)
    succ[tagged] = tagged
    bp[tagged, :, 0] = 1.0
    obs = np.zeros((num_x, num_a, num_y, 2))
    seen = np.zeros((num_x, num_y), bool)
    seen[np.arange(num_y), np.arange(num_y)] = True
    obs[..., 1] = seen[:, None, :]
    obs[..., 0] = ~seen[:, None, :]
    terminal = np.zeros(num_x, bool)
    terminal[tagged] = True
    f32 = lambda v: jnp.asarray(v, jnp.float32)
    names = tuple(f"r{r}c{c}" for r, c in cells)
    return MOMDP(successor=jnp.asarray(succ), branch_prob=f32(bp), observation=f32(obs), reward=f32(reward),
                 terminal=jnp.asarray(terminal), discount=f32(discount), initial_state=jnp.asarray(start, jnp.int32),
                 initial_belief=jnp.full((num_y,), 1.0 / num_y, jnp.float32), hidden_transition=f32(trans),
                 state_labels=names + ("tagged",), action_labels=tuple(moves) + ("tag",), hidden_labels=names,
                 observation_labels=("unseen", "seen"))


def tag_start_weights() -> np.ndarray:
    """``[X]`` the published start: the robot's cell uniform over the 29 cells (0 on "tagged")."""
    w = np.zeros(len(tag_cells()) + 1)
    w[:-1] = 1.0 / len(tag_cells())
    return w
