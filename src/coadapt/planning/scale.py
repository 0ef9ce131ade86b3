"""Scale: sweeps in memory-bounded chunks of observed states, and tables sharded over devices.

A sweep's largest intermediate is the successor values of every (state, action, branch,
observation, node): ``X A K O N`` floats per value table (times ``Y`` interpolation
vertices on the grid). `num_chunks` picks how many blocks of observed states a sweep is
cut into so that one block's intermediate fits ``memory_budget``; the blocks run one after
another inside the jitted loop (``lax.map``), all reading the previous sweep's table.

`shard_states` lays every per-state table out over a 1-D device mesh along the observed-
state axis (``jax.sharding.NamedSharding``, ``PartitionSpec("x")``); the jitted sweep is
unchanged and XLA's partitioner gathers the successor values it needs across devices (an
all-gather of the value table per sweep, ``X N`` floats, against ``X A K O N`` of local
work). On a GPU node the same code runs with the tables on the GPU (``JAX_PLATFORMS=cuda``);
on several hosts, ``jax.distributed.initialize()`` on each host and a mesh over
``jax.devices()`` (all hosts' devices) give the same layout, one block of states per device.

Both need the number of states to divide evenly, so the tables are padded with absorbing
states of value 0 that nothing reaches.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec


def num_chunks(intermediate_bytes: int, memory_budget: int) -> int:
    """Blocks of states per sweep so that one block's intermediate is under the budget."""
    return max(1, int(math.ceil(intermediate_bytes / max(memory_budget, 1))))


def padded_size(num_states: int, multiple: int) -> int:
    return int(math.ceil(num_states / multiple) * multiple)


def pad_axis0(a, size: int, fill):
    """Pad a per-state table's leading axis to ``size`` with ``fill`` (a value or an ``[extra, ...]`` array)."""
    a = np.asarray(a)
    extra = size - a.shape[0]
    if extra == 0:
        return a
    block = np.broadcast_to(np.asarray(fill, a.dtype), (extra,) + a.shape[1:])
    return np.concatenate([a, block])


def chunked_map(fn, per_state, chunks: int):
    """``fn(*blocks)`` over ``chunks`` blocks of the leading (state) axis, concatenated.

    ``fn`` must return an array whose leading axis is the block's states.
    """
    if chunks == 1:
        return fn(*per_state)
    blocks = [a.reshape((chunks, a.shape[0] // chunks) + a.shape[1:]) for a in per_state]
    out = jax.lax.map(lambda b: fn(*b), blocks)
    return out.reshape((-1,) + out.shape[2:])


def state_mesh(devices=None) -> Mesh:
    """A 1-D mesh named ``"x"`` over ``devices`` (default: all)."""
    devices = jax.devices() if devices is None else list(devices)
    return Mesh(np.asarray(devices), ("x",))


def shard_states(tables, mesh: Mesh, state_axes: dict):
    """Place a NamedTuple of tables on ``mesh``: field ``f`` split along axis ``state_axes[f]``, others replicated."""
    out = {}
    for name, value in tables._asdict().items():
        axis = state_axes.get(name)
        spec = [None] * jnp.ndim(value)
        if axis is not None:
            spec[axis] = "x"
        out[name] = jax.device_put(value, NamedSharding(mesh, PartitionSpec(*spec)))
    return type(tables)(**out)
