"""A fit's data split over JAX devices: the count rows sharded, the rest replicated.

The collapsed models score *unique count rows* (BAM's ``CountData.rows``, the habit blend's
``Rows``), padded to a power of two: the log-density is a sum over rows, and the
Rao-Blackwellised participant draws start from each row's conditional density. Laid out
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


def shard_data(data, fields: tuple, mesh: Mesh):
    """Place ``data`` on ``mesh``: the leaves under each dotted path in ``fields`` split along
    their first axis, every other array replicated.

    Raises:
      coadapt.errors.InputError: a sharded axis that the device count does not divide.

    Example:
      >>> import jax.numpy as jnp
      >>> from typing import NamedTuple
      >>> class D(NamedTuple):
      ...     rows: jnp.ndarray
      ...     scale: jnp.ndarray
      >>> d = shard_data(D(jnp.zeros((8, 2)), jnp.ones(3)), ("rows",), data_mesh())
      >>> d.rows.sharding.spec == PartitionSpec("data"), d.scale.sharding.spec == PartitionSpec()
      (True, True)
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
        for leaf in jax.tree_util.tree_leaves(sub):
            if np.shape(leaf)[0] % size:
                raise InputError(f"sharding {path}: {np.shape(leaf)[0]} rows do not split over {size} devices; "
                                 "use a power-of-two number of devices")
        out = _set(out, path, jax.tree_util.tree_map(put(split), sub))
    return out


def is_sharded(tree) -> bool:
    """True when some array of ``tree`` lives on more than one device."""
    return any(len(getattr(leaf, "sharding", None).device_set) > 1
               for leaf in jax.tree_util.tree_leaves(tree) if hasattr(leaf, "sharding"))
