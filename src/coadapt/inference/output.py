"""The size of a fit's output, planned before sampling, and its participant groups in blocks.

A fit's population parameters are a few numbers per draw; what grows with the data are the
participant-indexed variables (BAM's ``alpha``: draws x participants), the participant
log-likelihood (as much again) and the per-step log-likelihood (draws x steps). At 100,000
participants and 4 x 1000 draws each is 1.6 GB in float32, and assembling and writing them
copies them again. So `fit` first makes a `OutputPlan`:

* ``thin`` (``"auto"``): every ``thin``-th draw of each chain is kept, the smallest ``thin``
  for which each participant-indexed variable keeps at most `PARTICIPANT_VALUES` values
  (2e8: 100,000 participants keep every 2nd draw, 4 x 500 of 4 x 1000; 10,000 keep all);
* ``prior_draws`` (``"auto"``): 1000, fewer when participants x prior draws would pass
  `PRIOR_VALUES` (every participant's prior is the same distribution);
* ``step_log_likelihood`` (``"auto"``): kept unless it would pass 5e7 values;

and an estimate of the peak memory. A plan that cannot fit the memory limit (the memory
available now, or the caller's) is refused with `OutputTooLarge` (an `InputError`: exit
code 2 on the command line) before any sampling, saying how much it needs and which options
make it fit.

The participant groups are then computed a block of draws at a time (`blocks`, at most
`BLOCK_BYTES` per block) by the model's own ``complete`` and ``log_likelihood`` hooks, and
each block is stored at once: into NumPy arrays for an in-memory fit (`MemoryStore`), or
straight into the netCDF file (`FileStore` over a `NetcdfWriter`, HDF5 chunks) when `fit` is
given ``out=``, so peak memory does not grow with the output. Values are stored as float32.

Letters: C chains, D kept draws per chain, P participants, N logged steps, B draws per block.
"""

from __future__ import annotations

import math
import os
from typing import NamedTuple

import numpy as np

from coadapt.errors import InputError
from coadapt.inference import idata as idata_mod

PARTICIPANT_VALUES = 2e8  # participant-indexed values kept by "auto" thinning (per variable)
PRIOR_VALUES = 2e7  # participant-indexed prior values kept by "auto" prior draws
STEP_VALUES = 5e7  # per-step log-likelihood values kept by "auto"
BLOCK_BYTES = 256 * 2**20  # participant-indexed bytes computed at once
BASE_BYTES = 700 * 2**20  # the interpreter, JAX and its compiled programs
STEP_BYTES = 600  # per logged step: logs, features, the observed and constant groups (ids as text)
GB = 2**30


class OutputTooLarge(InputError):
    """A fit whose output cannot fit in memory; raised before any sampling."""


class OutputPlan(NamedTuple):
    """What a fit will keep and how much memory it needs.

    Attributes:
      participants, steps: P and N.
      chains, draws: C and the draws per chain the sampler produces.
      thin: every ``thin``-th draw of each chain is kept; kept: D, kept draws per chain.
      prior_draws: draws in the ``prior`` group.
      step_log_likelihood: whether the per-step group is computed.
      participant_values: participant-indexed values per draw (P x variables, the
        log-likelihood included).
      group_bytes: bytes of each group (``posterior``, ``log_likelihood``, ...).
      peak_bytes: estimated peak resident memory; streamed: whether groups go straight to a file.
      limit_bytes: the memory it must fit in.
      block: draws per block (B).
    """

    participants: int
    steps: int
    chains: int
    draws: int
    thin: int
    kept: int
    prior_draws: int
    step_log_likelihood: bool
    participant_values: int
    group_bytes: dict
    peak_bytes: int
    streamed: bool
    limit_bytes: int
    block: int
    limited: bool = False


def _own_rss() -> int:
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


def available_memory() -> int:
    """Bytes this process may hold at its peak: what it holds now plus ``MemAvailable``.

    (The plan's peak counts the logs and features the process already holds.)
    ``COADAPT_MEMORY_LIMIT`` in GB overrides.

    Example:
      >>> available_memory() > 0
      True
    """
    given = os.environ.get("COADAPT_MEMORY_LIMIT")
    if given:
        try:
            return int(float(given) * GB)
        except ValueError:
            raise InputError(f"COADAPT_MEMORY_LIMIT={given!r}: a number of GB expected") from None
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024 + _own_rss()
    except OSError:
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return 16 * GB


def _count(name, value, auto):
    if value == "auto":
        return auto
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise InputError(f"{name}={value!r}: a positive integer or 'auto' expected")
    return int(value)


def plan_output(*, participants: int, steps: int, chains: int, draws: int, participant_variables: int = 1,
                thin="auto", prior_draws="auto", step_log_likelihood="auto", has_step_log_likelihood: bool = True,
                streamed: bool = False, memory_limit=None) -> OutputPlan:
    """Plan a fit's output (see the module docstring); refuse nothing (see `check_plan`).

    Args:
      participants, steps: P and N of the logs.
      chains, draws: the sampler's chains and draws per chain.
      participant_variables: participant-indexed posterior values per participant and draw
        (BAM: 1, ``alpha``), the participant log-likelihood not counted.
      thin, prior_draws: a positive integer or ``"auto"``; prior_draws may be 0 (no prior group).
      step_log_likelihood: True, False or ``"auto"``; has_step_log_likelihood: whether the
        model has the per-step hook.
      streamed: the participant groups go straight to a file.
      memory_limit: bytes (default `available_memory`).

    Example:
      >>> p = plan_output(participants=100_000, steps=3_500_000, chains=4, draws=1000)
      >>> p.thin, p.kept, p.prior_draws, p.step_log_likelihood
      (2, 500, 200, False)
      >>> plan_output(participants=1000, steps=35_000, chains=4, draws=1000).thin
      1
    """
    P, N, C = int(participants), int(steps), int(chains)
    per_draw = P * (int(participant_variables) + 1)
    auto_thin = max(1, math.ceil(C * draws * P / PARTICIPANT_VALUES))
    thin = _count("thin", thin, auto_thin)
    kept = math.ceil(draws / thin)
    if prior_draws == 0:
        prior = 0
    else:
        prior = _count("prior_draws", prior_draws, int(min(1000, max(1, PRIOR_VALUES // max(P, 1)))))
    if step_log_likelihood not in (True, False, "auto"):
        raise InputError(f"step_log_likelihood={step_log_likelihood!r}: expected True, False or 'auto'")
    steps_on = bool(has_step_log_likelihood) and (step_log_likelihood is True or (
        step_log_likelihood == "auto" and C * kept * N <= STEP_VALUES))
    groups = {
        "posterior": 4 * C * kept * P * int(participant_variables),
        "log_likelihood": 4 * C * kept * P,
        "prior": 4 * prior * P * int(participant_variables),
        "log_likelihood_steps": 4 * C * kept * N if steps_on else 0,
    }
    block = max(1, min(C * kept, BLOCK_BYTES // max(4 * (per_draw + (N if steps_on else 0)), 1)))
    held = 0 if streamed else sum(groups.values())
    # two blocks (the next is computed while one is stored), a float32 copy and the hooks' temporaries
    work = 4 * 4 * block * (per_draw + (N if steps_on else 0))
    summary_work = 12 * 8 * min(C * kept * P, 2**22)  # the diagnostics' chunks in flight, in float64 (`coadapt.inference.summary`)
    peak = BASE_BYTES + STEP_BYTES * N + held + max(work, summary_work) + (held if not streamed else 0) // 2
    limit = available_memory() if memory_limit is None else int(memory_limit)
    return OutputPlan(P, N, C, int(draws), thin, kept, prior, steps_on, per_draw, groups, int(peak), bool(streamed),
                      limit, int(block), memory_limit is not None)


def _size(n: float) -> str:
    if n >= 0.1 * GB:
        return f"{n / GB:.1f} GB"
    return f"{n / 2**20:.0f} MB" if n >= 2**20 else f"{n / 2**10:.0f} kB"


def format_plan(plan: OutputPlan) -> str:
    """The plan in two lines, printed before sampling.

    Example:
      >>> print(format_plan(plan_output(participants=100_000, steps=3_500_000, chains=4, draws=1000,
      ...                               memory_limit=8 * GB, streamed=True)))  # doctest: +ELLIPSIS
      output: 100,000 participants x 4 chains x 500 draws (every 2nd of 1000), 200 prior draws; ...
      ...
    """
    g = plan.group_bytes
    every = "" if plan.thin == 1 else f" (every {_ordinal(plan.thin)} of {plan.draws})"
    steps = (f"log_likelihood_steps {_size(g['log_likelihood_steps'])}" if plan.step_log_likelihood
             else f"log_likelihood_steps skipped ({plan.chains * plan.kept * plan.steps:.2g} values)")
    return (f"output: {plan.participants:,} participants x {plan.chains} chains x {plan.kept} draws{every}, "
            f"{plan.prior_draws} prior draws; posterior {_size(g['posterior'])}, log_likelihood "
            f"{_size(g['log_likelihood'])}, prior {_size(g['prior'])}, {steps}, float32\n"
            f"memory: about {_size(plan.peak_bytes)} at peak of {_size(plan.limit_bytes)} "
            f"{'allowed' if plan.limited or 'COADAPT_MEMORY_LIMIT' in os.environ else 'available'}"
            f"{'; participant groups written to the file in blocks of ' + str(plan.block) + ' draws' if plan.streamed else ''}")


def _ordinal(n: int) -> str:
    return f"{n}{'th' if 10 <= n % 100 <= 20 else {1: 'st', 2: 'nd', 3: 'rd'}.get(n % 10, 'th')}"


def check_plan(plan: OutputPlan, spell=None) -> None:
    """Refuse a plan whose peak memory passes its limit, saying what would make it fit.

    ``spell`` maps option names to the caller's spelling (the command line's ``--thin``).

    Example:
      >>> plan = plan_output(participants=1_000_000, steps=35_000_000, chains=4, draws=1000, thin=1,
      ...                    memory_limit=8 * GB)
      >>> check_plan(plan)  # doctest: +ELLIPSIS
      Traceback (most recent call last):
      ...
      coadapt.inference.output.OutputTooLarge: the fit's output needs about ... GB of memory and 8.0 GB is allowed ...
    """
    if plan.peak_bytes <= plan.limit_bytes:
        return
    spell = {"thin": "thin=", "out": "out=", "step_log_likelihood": "step_log_likelihood=False",
             "prior_draws": "prior_draws=", **(spell or {})}
    fixed = BASE_BYTES + STEP_BYTES * plan.steps
    hints = []
    if not plan.streamed:
        hints.append(f"write it to a file ({spell['out']}POST.nc): the participant groups then go to disk in blocks")
    if plan.step_log_likelihood:
        hints.append(f"{spell['step_log_likelihood']} saves {_size(plan.group_bytes['log_likelihood_steps'])}")
    room = plan.limit_bytes - fixed - 12 * 8 * 2**22
    if room > 0 and not plan.streamed:
        per_kept = 4 * plan.chains * plan.participant_values * 1.5 + (4 * plan.chains * plan.steps * 1.5 if plan.step_log_likelihood else 0)
        kept = int(room // per_kept)
        if kept >= 1:
            hints.append(f"{spell['thin']}{math.ceil(plan.draws / kept)} keeps {kept} draws per chain")
    if fixed > plan.limit_bytes:
        hints.append(f"the logs ({plan.steps:,} steps), Python and JAX alone need about {_size(fixed)}: "
                     "fit a subset of the participants")
    raise OutputTooLarge(
        f"the fit's output needs about {_size(plan.peak_bytes)} of memory and {_size(plan.limit_bytes)} is "
        f"{'allowed' if plan.limited or 'COADAPT_MEMORY_LIMIT' in os.environ else 'available'} "
        f"({plan.participants:,} participants, {plan.chains} x {plan.kept} draws kept); nothing was sampled. "
        + ("To make it fit: " + "; ".join(hints) + "." if hints else ""))


def check_rows(rows: int, memory_limit=None) -> None:
    """Refuse, before reading them, logs whose steps alone cannot fit the memory (`STEP_BYTES` each).

    Example:
      >>> check_rows(10**9, memory_limit=8 * GB)  # doctest: +ELLIPSIS
      Traceback (most recent call last):
      ...
      coadapt.inference.output.OutputTooLarge: 1,000,000,000 logged steps need about ... GB ...
    """
    limit = available_memory() if memory_limit is None else int(memory_limit)
    need = BASE_BYTES + STEP_BYTES * int(rows)
    if need > limit:
        raise OutputTooLarge(
            f"{int(rows):,} logged steps need about {_size(need)} of memory to read and fit (about {STEP_BYTES} bytes "
            f"a step: the logs, the model's features, the observed and constant groups) and "
            f"{'the limit is ' + _size(limit) if memory_limit is not None or 'COADAPT_MEMORY_LIMIT' in os.environ else _size(limit) + ' is available'}; "
            "nothing was read. "
            "Fit a subset of the participants, or on a machine with more memory.")


def blocks(total: int, size: int):
    """``(start, stop)`` ranges of ``size`` over ``total`` flat draws (chain-major).

    Example:
      >>> list(blocks(5, 2))
      [(0, 2), (2, 4), (4, 5)]
    """
    return [(i, min(i + size, total)) for i in range(0, total, size)]


TEXT_AS_CHARACTERS = 4096
"""String variables with this many values or more are stored as fixed-width characters."""


def text_encoding(ds) -> dict:
    """netCDF encodings that store ``ds``'s long string variables as fixed-width characters.

    xarray stores strings as HDF5 variable-length strings by default and reads those
    eagerly when a file is opened: 3.5 million step labels (``step_session``) took 8 s at
    every `arviz.from_netcdf`. Fixed-width characters (``dtype="S1"``, UTF-8) open lazily and
    read back as the same strings. Index coordinates keep the default (xarray loads them anyway).

    Example:
      >>> import numpy as np, xarray as xr
      >>> ds = xr.Dataset({"who": ("step", np.array(["p1"] * 5000)), "few": ("k", np.array(["a", "b"]))})
      >>> text_encoding(ds)
      {'who': {'dtype': 'S1'}}
    """
    return {name: {"dtype": "S1"} for name, var in ds.data_vars.items()
            if var.dtype.kind in "OUS" and var.size >= TEXT_AS_CHARACTERS}


class NetcdfWriter:
    """Write InferenceData groups into one netCDF file, big variables a block at a time.

    The small groups (and every group's coordinates and attributes) are written by xarray;
    big variables are created with `h5netcdf` in HDF5 chunks and filled by `write_rows`.
    The result reads back with `arviz.from_netcdf`.
    """

    def __init__(self, path):
        self.path = str(path)
        self._started = False
        self._file = None

    def dataset(self, group: str, ds) -> None:
        """Write an `xarray.Dataset` as ``group`` (coordinates, small variables, attributes)."""
        self.close_file()
        ds.to_netcdf(self.path, mode="a" if self._started else "w", group=group, engine="h5netcdf",
                     encoding=text_encoding(ds))
        self._started = True

    def _h5(self):
        if self._file is None:
            import h5netcdf

            self._file = h5netcdf.File(self.path, "a")
        return self._file

    def variable(self, group: str, name: str, dims: tuple, shape: tuple, dtype=np.float32):
        """Create ``group/name`` with ``dims`` of ``shape``; returns the variable to write into."""
        g = self._h5()[group]
        for dim, size in zip(dims, shape):
            if dim not in g.dimensions:
                g.dimensions[dim] = size
        chunks = tuple(max(1, min(s, c)) for s, c in zip(shape, (1, 256) + (4096,) * (len(shape) - 2)))
        return g.create_variable(name, dims, dtype=dtype, chunks=chunks if all(shape) else None)

    def lookup(self, group: str, name: str):
        """The variable ``group/name`` of the open file."""
        return self._h5()[group].variables[name]

    def set_attrs(self, attrs: dict) -> None:
        """Set attributes on every group."""
        f = self._h5()
        for group in f.groups.values():
            group.attrs.update(attrs)

    def close_file(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


def write_rows(target, start: int, values, kept: int) -> None:
    """Store flat draws ``start .. start + n`` (chain-major, ``kept`` per chain) of ``[n, ...]`` values.

    ``target`` is ``[C, D, ...]``: a NumPy array or an h5netcdf variable.

    Example:
      >>> out = np.zeros((2, 3, 1))
      >>> write_rows(out, 2, np.arange(3.0)[:, None], 3)
      >>> out[..., 0].tolist()
      [[0.0, 0.0, 0.0], [1.0, 2.0, 0.0]]
    """
    values = np.asarray(values)
    i = 0
    while i < len(values):
        chain, draw = divmod(start + i, kept)
        n = min(kept - draw, len(values) - i)
        target[chain, draw:draw + n] = values[i:i + n]
        i += n


class MemoryStore:
    """Blocks of a fit's draws into NumPy arrays ``[C, D, ...]`` (participant-indexed ones as float32).

    ``put(start, part, ll, steps_ll, big, kept)`` stores the block of flat draws starting at
    ``start`` (`write_rows` places it across chains); ``big(name)`` says which variables are
    participant-indexed.
    """

    def __init__(self, shape):
        self.shape, self.arrays, self.ll, self.steps_ll = shape, {}, None, None

    def _target(self, current, values, dtype=None):
        if current is None:
            current = np.empty(self.shape + values.shape[1:], dtype or values.dtype)
        return current

    def put(self, start, part, ll, steps_ll, big, kept):
        for name, v in part.items():
            self.arrays[name] = self._target(self.arrays.get(name), v, np.float32 if big(name) else None)
            write_rows(self.arrays[name], start, v, kept)
        self.ll = self._target(self.ll, ll, np.float32)
        write_rows(self.ll, start, ll, kept)
        if steps_ll is not None:
            self.steps_ll = self._target(self.steps_ll, steps_ll, np.float32)
            write_rows(self.steps_ll, start, steps_ll, kept)


class FileStore(MemoryStore):
    """Participant-indexed blocks straight into the netCDF file of a `NetcdfWriter`; the rest in
    memory until `finish`, which writes the small groups through `coadapt.inference.idata.build`."""

    def __init__(self, writer, shape, participant_ids, described, spec, attrs):
        super().__init__(shape)
        self.writer, self.spec, self.described = writer, spec, described
        self.attrs = idata_mod.clean_attrs(attrs)
        self.coords = {"chain": np.arange(shape[0]), "draw": np.arange(shape[1]),
                       "participant": np.asarray(participant_ids).astype(str), **(described.get("coords") or {})}
        self.dims = dict(described.get("dims") or {})
        self.files = {}
        self._skeletons = set()

    def _skeleton(self, group, extra_dims=()):
        if group in self._skeletons:
            return
        import xarray as xr

        names = ("chain", "draw", "participant") + tuple(d for d in extra_dims if d in self.coords)
        self.writer.dataset(group, xr.Dataset(coords={d: self.coords[d] for d in dict.fromkeys(names)}, attrs=self.attrs))
        self._skeletons.add(group)

    def _file_var(self, group, name, dims, values):
        if (group, name) not in self.files:
            self._skeleton(group, dims)
            self.writer.variable(group, name, ("chain", "draw") + tuple(dims), self.shape + values.shape[1:])
            self.files[(group, name)] = dims
        return self.writer.lookup(group, name)  # a fresh handle: writing a skeleton reopens the file

    def put(self, start, part, ll, steps_ll, big, kept):
        for name, v in part.items():
            if big(name):
                dims = ["participant"] if name in self.spec.participant_sites else self.dims[name]
                write_rows(self._file_var("posterior", name, dims, v), start, v.astype(np.float32), kept)
            else:
                self.arrays[name] = self._target(self.arrays.get(name), v)
                write_rows(self.arrays[name], start, v, kept)
        obs = self.spec.observation
        write_rows(self._file_var("log_likelihood", obs, ["participant"], ll), start, ll.astype(np.float32), kept)
        if steps_ll is not None:
            self.coords.setdefault("step", np.arange(steps_ll.shape[1]))
            write_rows(self._file_var("log_likelihood_steps", obs, ["step"], steps_ll), start,
                              steps_ll.astype(np.float32), kept)

    def finish(self, prior, stats, losses):
        """The population variables, then the small groups, through the same builder as in memory."""
        writer = self.writer
        big_names = {name for (group, name) in self.files if group == "posterior"}
        for name, v in self.arrays.items():
            dims = ["participant"] if name in self.spec.participant_sites else self.dims.get(name, [])
            dims = list(dims) or [f"{name}_dim_{i}" for i in range(v.ndim - 2)]
            var = writer.variable("posterior", name, ("chain", "draw") + tuple(dims), v.shape, v.dtype)
            var[...] = v
        names = set(self.arrays) | big_names
        prior = {k: v for k, v in (prior or {}).items() if k in names} or None
        small = idata_mod.build(
            {}, participant_ids=self.coords["participant"], participant_sites=self.spec.participant_sites, prior=prior,
            obs_name=self.spec.observation, sample_stats=stats, observed=self.described.get("observed"),
            constant=self.described.get("constant"), coords=self.described.get("coords"), dims=self.described.get("dims"),
            losses=losses, attrs=self.attrs)
        for group in small.groups():
            writer.dataset(group, small[group])
        writer.close_file()
