"""A fit's data split over JAX devices: the count rows sharded, the rest replicated.

The collapsed models score *unique count rows* (BAM's ``CountData.rows``, the habit blend's
``Rows``), padded to a power of two: the log-density is a sum over rows, and the
Rao-Blackwellised participant draws start from each row's conditional density. The types
mixture scores per-participant counts (``JointCounts``): ``shard_data(..., pad=True)``
appends participants with zero counts up to a multiple of the device count, each adding
``log sum_k w_k = 0`` to the log-density, in the sampler's data only (the hooks keep the
real participants; `coadapt.models.registry.HumanModel.shard_pad`). Laid out
along a 1-D device mesh (``jax.sharding.NamedSharding``, ``PartitionSpec("data")``), the
jitted sampler and hooks are unchanged: XLA's partitioner computes each device's rows
where they live and all-reduces the sum (one scalar and its gradient per step), as the
planner's `coadapt.planning.scale.shard_states` does with its tables. The chains then run
vectorised on the mesh instead of one per device.

* One host, several devices: ``coadapt --devices 4 fit bam LOGS --out POST.nc --shard``
  on CPU (host devices), or GPUs as they are (``JAX_PLATFORMS=cuda``).
* Several hosts: start the same command on every host with ``COADAPT_DISTRIBUTED=1`` (and
  JAX's ``JAX_COORDINATOR_ADDRESS``, ``JAX_NUM_PROCESSES``, ``JAX_PROCESS_ID``, or a
  cluster JAX detects: SLURM, Open MPI); `coadapt.cli` then calls
  ``jax.distributed.initialize()`` before anything else, and the mesh spans every host's
  devices (``jax.devices()``). No cluster code of our own.

Letters: U unique rows (a multiple of the device count), N devices.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from coadapt.errors import InputError


def data_mesh(devices=None) -> Mesh:
    """A 1-D mesh named ``"data"`` over ``devices`` (default: every device of every host).

    Example:
      >>> data_mesh().axis_names
      ('data',)
    """
    devices = jax.devices() if devices is None else list(devices)
    return Mesh(np.asarray(devices), ("data",))


def _get(tree, path):
    for part in path.split("."):
        tree = getattr(tree, part)
    return tree


def _set(tree, path, value):
    head, _, rest = path.partition(".")
    inner = value if not rest else _set(getattr(tree, head), rest, value)
    return tree._replace(**{head: inner})


def shard_data(data, fields: tuple, mesh: Mesh, *, pad: bool = False):
    """Place ``data`` on ``mesh``: the leaves under each dotted path in ``fields`` split along
    their first axis, every other array replicated.

    Args:
      data: a NamedTuple pytree (nested NamedTuples for dotted paths).
      fields: dotted paths, e.g. ``("counts.rows", "counts.multiplicity")``.
      mesh: a 1-D mesh (`data_mesh`).
      pad: append zeros along the first axis of every leaf under ``fields`` up to a multiple
        of the device count (instead of refusing an axis that does not split). Only for
        data in which a zero row adds nothing to what reads it (the types mixture's
        zero-count participants in the sampler's log-density); the result has more rows
        than ``data``.

    Raises:
      coadapt.errors.InputError: without ``pad``, a sharded axis that the device count does
        not divide.

    Example:
      >>> import jax.numpy as jnp
      >>> from typing import NamedTuple
      >>> class D(NamedTuple):
      ...     rows: jnp.ndarray
      ...     scale: jnp.ndarray
      >>> d = shard_data(D(jnp.zeros((8, 2)), jnp.ones(3)), ("rows",), data_mesh())
      >>> d.rows.sharding.spec == PartitionSpec("data"), d.scale.sharding.spec == PartitionSpec()
      (True, True)
      >>> p = shard_data(D(jnp.ones((3, 2)), jnp.ones(3)), ("rows",), data_mesh(), pad=True)
      >>> p.rows.shape[0] % jax.device_count(), float(p.rows.sum()), p.scale.shape
      (0, 6.0, (3,))
    """
    size = mesh.devices.size
    replicated = NamedSharding(mesh, PartitionSpec())
    split = NamedSharding(mesh, PartitionSpec("data"))

    def put(sharding):
        def one(leaf):
            if not hasattr(leaf, "shape") or not hasattr(leaf, "dtype"):
                return leaf
            return jax.device_put(leaf, sharding)
        return one

    out = jax.tree_util.tree_map(put(replicated), data)
    for path in fields:
        sub = _get(data, path)
        if pad:
            sub = jax.tree_util.tree_map(lambda leaf: _pad_rows(leaf, size), sub)
        for leaf in jax.tree_util.tree_leaves(sub):
            if np.shape(leaf)[0] % size:
                raise InputError(f"sharding {path}: {np.shape(leaf)[0]} rows do not split over {size} devices; "
                                 "use a power-of-two number of devices")
        out = _set(out, path, jax.tree_util.tree_map(put(split), sub))
    return out


def _pad_rows(leaf, size: int):
    """``leaf`` with zero rows appended along its first axis up to a multiple of ``size``."""
    if not hasattr(leaf, "shape") or not hasattr(leaf, "dtype"):
        return leaf
    extra = -np.shape(leaf)[0] % size
    if not extra:
        return leaf
    widths = [(0, extra)] + [(0, 0)] * (np.ndim(leaf) - 1)
    return np.pad(leaf, widths) if isinstance(leaf, np.ndarray) else jnp.pad(leaf, widths)


def is_sharded(tree) -> bool:
    """True when some array of ``tree`` lives on more than one device."""
    return any(len(getattr(leaf, "sharding", None).device_set) > 1
               for leaf in jax.tree_util.tree_leaves(tree) if hasattr(leaf, "sharding"))
