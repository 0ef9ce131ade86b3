"""Build `arviz.InferenceData` in coadapt's layout (SPEC section 5).

Groups and variables (letters: C chains, D draws, P participants, N logged steps):

* ``posterior``: ``alpha`` (chain, draw, participant); ``eps`` (chain, draw) when
  inferred; ``alpha_mean``, ``alpha_concentration`` (chain, draw) when hierarchical.
  The ``participant`` coordinate holds the participant ids of the logs.
* ``log_likelihood``: ``human_action`` (chain, draw, step): log p(a_t | alpha_i, eps) of
  every real logged step, ``step`` running over the (session, step) pairs in log order;
  ``by_participant`` (chain, draw, participant): log p(all steps of i | population
  draw) with alpha_i integrated out (for participant-level LOO; `az.loo` needs
  ``var_name``).
* ``observed_data``: ``human_action`` (step).
* ``constant_data``: ``step_session``, ``step_participant`` (step, str), ``step_t``
  (step, int) locate each step; ``class_counts`` (participant, step_class).
* ``sample_stats``: NUTS: ``diverging``, ``lp``, ``acceptance_rate``, ``n_steps``,
  ``tree_depth``, ``step_size`` (chain, draw); SVI: ``svi_loss`` (svi_step), the loss trace.
* ``attrs`` (every group): ``model``, ``k``, ``alpha_prior``, ``method``, ``collapsed``
  (0/1), ``eps_fixed`` (NaN when inferred), ``alpha_grid`` (floats), ``seed``,
  ``log_likelihood`` (which variables were stored). Only numbers and strings, so that
  `to_netcdf` / `from_netcdf` round-trip.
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


def build(posterior: dict, *, participant_ids, sample_stats: dict | None = None, losses=None,
          log_likelihood: dict | None = None, observed: dict | None = None, constant: dict | None = None,
          attrs: dict | None = None, extra_dims: dict | None = None) -> az.InferenceData:
    """Assemble the groups above from dicts of numpy arrays (``[chain, draw, ...]``).

    Example:
      >>> import numpy as np
      >>> idata = build({"alpha": np.zeros((2, 3, 4))}, participant_ids=np.array(["a", "b", "c", "d"]))
      >>> idata.posterior["alpha"].dims
      ('chain', 'draw', 'participant')
    """
    dims = {"alpha": ["participant"], "by_participant": ["participant"], "human_action": ["step"],
            "step_session": ["step"], "step_participant": ["step"], "step_t": ["step"],
            "class_counts": ["participant", "step_class"]}
    dims.update(extra_dims or {})
    coords = {"participant": np.asarray(participant_ids).astype(str)}
    groups = {"posterior": posterior}
    if sample_stats:
        groups["sample_stats"] = sample_stats
    if log_likelihood:
        groups["log_likelihood"] = log_likelihood
    if observed:
        groups["observed_data"] = observed
    if constant:
        groups["constant_data"] = constant
    idata = az.from_dict(**groups, coords=coords, dims=dims)
    if losses is not None and len(losses):
        loss = xr.Dataset({"svi_loss": (("svi_step",), np.asarray(losses, np.float64))}, attrs=clean_attrs(attrs or {}))
        if "sample_stats" in idata.groups():
            idata.sample_stats["svi_loss"] = loss["svi_loss"]
        else:
            idata.add_groups(sample_stats=loss)
    for group in idata.groups():
        idata[group].attrs.update(clean_attrs(attrs or {}))
    return idata
