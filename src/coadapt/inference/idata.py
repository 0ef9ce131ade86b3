"""Build `arviz.InferenceData` in coadapt's layout (SPEC section 5, as amended by issue 12).

Groups and variables (letters: C chains, D draws, P participants, N logged steps); shown
for BAM, the same for every registered model with its own names:

* ``posterior``: ``alpha`` (chain, draw, participant); ``eps`` (chain, draw) when
  inferred; ``alpha_mean``, ``alpha_concentration`` (chain, draw) when hierarchical.
  The ``participant`` coordinate holds the participant ids of the logs.
* ``prior``: the same variables drawn from the prior (for ``az.plot_dist_comparison``).
* ``log_likelihood``: one variable, named after the observation (``human_action``), with
  dims (chain, draw, participant): log p(participant i's data | population draw), the
  participant's own parameters integrated out (`coadapt.models.registry`'s contract). It
  is the unit `az.loo` and `az.compare` leave out: one person.
* ``log_likelihood_steps``: ``human_action`` (chain, draw, step), log p(a_t | alpha_i, eps)
  of every logged step at each draw's own alpha_i (for step-level checks; LOO over steps
  is not leave-one-person-out). ``step`` coordinate: ``"<session>/<t>"``.
* ``observed_data``: ``human_action`` (step), integer codes; ``constant_data``:
  ``human_action_label`` (human_action_code) maps codes to the task's labels;
  ``step_session``, ``step_participant``, ``step_t`` locate each step; ``class_counts``.
* ``sample_stats``: NUTS: ``diverging``, ``lp``, ``energy``, ``acceptance_rate``,
  ``n_steps``, ``tree_depth``, ``step_size`` (chain, draw).
* ``svi`` (SVI fits only): ``loss`` (svi_step), the negative ELBO per optimisation step.
* ``attrs`` (every group): ``model``, ``method``, ``seed``, ``draws_meaning``, the model's
  settings (BAM: ``k``, ``alpha_prior``, ``eps_fixed`` (NaN when inferred),
  ``alpha_grid``, ...), and the diagnostics' ``converged`` flag (0/1). Only numbers,
  strings and numeric arrays, so that `to_netcdf` / `from_netcdf` round-trip.
"""

from __future__ import annotations

import arviz as az
import numpy as np
import xarray as xr


def clean_attrs(attrs: dict) -> dict:
    """Attributes netCDF can store: numbers, strings and numeric arrays (bools as 0/1)."""
    out = {}
    for name, value in attrs.items():
        if value is None:
            continue
        if isinstance(value, (bool, np.bool_)):
            value = int(value)
        elif isinstance(value, (list, tuple, np.ndarray)):
            value = np.asarray(value, np.float64)
        out[name] = value
    return out


def _sampled(data: dict, coords: dict, dims: dict, attrs: dict):
    if not data:
        return None
    return az.dict_to_dataset({k: np.asarray(v) for k, v in data.items()}, coords=coords, dims=dims, attrs=attrs)


def _plain(data: dict, coords: dict, dims: dict, attrs: dict):
    if not data:
        return None
    variables = {}
    for name, value in data.items():
        value = np.asarray(value)
        var_dims = dims.get(name) or [f"{name}_dim_{i}" for i in range(value.ndim)]
        variables[name] = (tuple(var_dims), value)
    used = {d for v in variables.values() for d in v[0]}
    return xr.Dataset(variables, coords={d: coords[d] for d in used if d in coords}, attrs=attrs)


def build(posterior: dict, *, participant_ids, participant_sites=("alpha",), obs_name: str = "human_action",
          prior: dict | None = None, sample_stats: dict | None = None, log_likelihood=None, log_likelihood_steps=None,
          observed: dict | None = None, constant: dict | None = None, coords: dict | None = None, dims: dict | None = None,
          losses=None, attrs: dict | None = None) -> az.InferenceData:
    """Assemble the groups above from numpy arrays (``[chain, draw, ...]`` where sampled).

    Args:
      posterior: variable -> ``[C, D, ...]``; prior: variable -> ``[1, D', ...]``.
      participant_ids: ``[P]`` the ``participant`` coordinate.
      participant_sites: posterior variables whose last axis is the participant.
      obs_name: the observation's name (the variable in the log-likelihood groups).
      log_likelihood: ``[C, D, P]``; log_likelihood_steps: ``[C, D, N]``.
      observed, constant: plain variables (dims from ``dims``).
      coords, dims: extra coordinates and dims by variable name (observed, constant and
        posterior variables other than the participant sites).
      losses: the SVI loss trace.
      attrs: attributes stored on every group.

    Example:
      >>> import numpy as np
      >>> idata = build({"alpha": np.zeros((2, 3, 4))}, participant_ids=np.array(["a", "b", "c", "d"]),
      ...               log_likelihood=np.zeros((2, 3, 4)))
      >>> idata.posterior["alpha"].dims, idata.log_likelihood["human_action"].dims
      (('chain', 'draw', 'participant'), ('chain', 'draw', 'participant'))
    """
    attrs = clean_attrs(attrs or {})
    coords = {"participant": np.asarray(participant_ids).astype(str), **(coords or {})}
    dims = dict(dims or {})
    site_dims = {name: ["participant"] for name in participant_sites}
    site_dims.update({name: d for name, d in dims.items() if name in posterior})
    groups = {}
    groups["posterior"] = _sampled(posterior, coords, site_dims, attrs)
    if prior:
        groups["prior"] = _sampled(prior, coords, site_dims, attrs)
    if sample_stats:
        groups["sample_stats"] = _sampled(sample_stats, coords, {}, attrs)
    if log_likelihood is not None:
        groups["log_likelihood"] = _sampled({obs_name: log_likelihood}, coords, {obs_name: ["participant"]}, attrs)
    if observed:
        groups["observed_data"] = _plain(observed, coords, dims, attrs)
    if constant:
        groups["constant_data"] = _plain(constant, coords, dims, attrs)
    idata = az.InferenceData(**{k: v for k, v in groups.items() if v is not None})
    if log_likelihood_steps is not None:
        idata.add_groups(log_likelihood_steps=_sampled({obs_name: log_likelihood_steps}, coords, {obs_name: ["step"]}, attrs))
    if losses is not None and len(losses):
        idata.add_groups(svi=xr.Dataset({"loss": (("svi_step",), np.asarray(losses, np.float64))}, attrs=attrs))
    return idata


def set_attrs(idata, **attrs) -> None:
    """Set attributes on every group of ``idata``."""
    clean = clean_attrs(attrs)
    for group in idata.groups():
        idata[group].attrs.update(clean)
