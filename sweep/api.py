"""The Python interface for notebooks and scripts: the same steps as the command line.

    >>> from sweep import api
    >>> inp = api.read_spec("my_sweep.toml")         # read and check (milliseconds, no FE)
    >>> spec = api.plan(inp)                         # mesh, form and step chosen by measurement
    >>> print(spec["mesh_reason"], spec["dt_reason"])
    >>> summary = api.run(spec, "my_sweep.h5", jobs=2)
    >>> ds = api.open_result("my_sweep.h5")          # an xarray.Dataset with named dimensions
    >>> ds["rms_mm"].sel(target="trial_1").argmin("point")  # the grid's best point for trial 1
    >>> api.best_fits("my_sweep.h5")["joint"]        # the top grid points of a target (pandas)

Units are the engine's (README, "Units"): lengths in mm where a name ends in ``_mm``, moduli
in Pa, viscosities in Pa s, times in s.

:func:`read_spec` checks every field and the scene's physics (supports, loads, markers) and
plans nothing; :func:`plan` runs the mesh, form and time-step checks (seconds of FE work for a
fine mesh), as ``rheosweep run`` does before its grid. :func:`load_spec` is both. The plan's
choices and reasons are ``spec["mesh_reason"]``, ``spec["form_reason"]``, ``spec["dt_reason"]``;
a result file stores them and :func:`open_result` shows them in ``attrs["spec_json"]``.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

__all__ = ["read_spec", "plan", "load_spec", "default_spec", "run", "open_result", "best_fits", "fit_intervals", "fit_table"]


def read_spec(path):
    """A spec file (TOML or JSON) read and checked, not planned: a
    :class:`~sweep.engine.spec.SweepInput`. Bad input raises
    :class:`~sweep.engine.spec.SpecError` with the message ``rheosweep run`` prints."""
    from sweep.engine.spec import read_spec_file

    return read_spec_file(path)


def plan(inp, jobs: int | None = None):
    """A read spec planned (:func:`sweep.engine.spec.plan`): the
    :class:`~sweep.engine.spec.SweepSpec` a run takes, its mesh, form and step chosen with
    their reasons and estimates; with ``jobs``, also its chunks for that many workers
    (``.chunks``, a :class:`~sweep.engine.choices.ChunkPlan`), which :func:`run` then uses."""
    from sweep.engine.spec import plan as plan_spec

    return plan_spec(inp, jobs=jobs)


def load_spec(path):
    """A spec file (TOML or JSON) read, checked and planned: a
    :class:`~sweep.engine.spec.SweepSpec`. Bad input raises
    :class:`~sweep.engine.spec.SpecError` with the message ``rheosweep run`` prints."""
    from sweep.engine.spec import load_spec_file

    return load_spec_file(path)


def default_spec():
    """The embedded default sweep (what ``rheosweep`` runs without arguments), planned."""
    from sweep.engine.spec import DEFAULT_SPEC, validate_spec

    return validate_spec(DEFAULT_SPEC)


def run(spec, out, jobs: int = 2, resume: bool = False, refine: bool = True, quiet: bool = True,
        backend: str = "loky") -> dict:
    """Run (or, with ``resume``, continue) ``spec`` into the HDF5 file ``out``, as ``rheosweep
    run``: grid, best fits and refinement, crash-safe. Returns the summary dict (counts of
    ok/unstable/rejected points, seconds). No figure is drawn (``rheosweep run`` draws it)."""
    from sweep.engine.runner import run_sweep, shutdown_workers

    try:
        return run_sweep(spec, Path(out), jobs=jobs, backend=backend, quiet=quiet,
                         resume="require" if resume else "auto", refine=refine)
    finally:
        shutdown_workers()


def _text(v):
    return v.decode() if isinstance(v, bytes) else v


def open_result(path):
    """A finished result file as an :class:`xarray.Dataset` (read into memory; the file is closed).

    Dimensions: ``point`` (grid points), ``state`` (the data's frames, with their nominal
    ``time_s``), ``marker`` (compared
    markers, with ``trial`` and ``marker_id`` coordinates), ``axis`` (``x``, ``y`` and in 3D
    ``z``: the object frame), ``target`` (the fit targets). Variables: every swept parameter
    and per-point field of ``/points`` over ``point``; ``displacement_mm`` (point, state,
    marker, axis) where the file keeps it; ``measured_mm`` (state, marker, axis),
    ``initial_mm`` (marker, axis); ``rms_mm`` and ``max_mm`` (target, point) for the single-offset targets
    (``joint``, one offset per trial, is a minimum over offset pairs: :func:`best_fits`). With
    measured forces ([forces]) ``rms_mm`` and ``max_mm`` are the combined misfit, beside
    ``marker_rms_mm``, ``force_rms_N`` and ``chi2`` (target, point), ``measured_force_N``
    (force_time_s, record) and ``force_N`` (point, force_time_s, record) where the file keeps it.
    The file's attributes (spec, reasons, provenance) are the dataset's ``attrs``. A file that
    is unfinished, damaged or no result raises :class:`~sweep.engine.storage.ResultFileError`
    in one line, as ``rheosweep table`` says it."""
    import xarray as xr

    from sweep.engine.storage import ResultFileError, open_finished, read_guard

    with read_guard(path, ResultFileError, "its points, markers or errors"):
        with open_finished(path, ResultFileError) as f:
            labels = f["markers/labels"][:]
            measured = f["markers/measured_mm"][:]
            n_axes = measured.shape[-1]
            axis = ["x", "y", "z"][:n_axes]
            coords = dict(point=np.arange(int(f.attrs["n_points"])), axis=axis,
                          state=np.arange(measured.shape[0]),
                          time_s=("state", np.asarray(f["markers/nominal_times_s"][:], dtype=float)),
                          trial=("marker", labels[:, 0].astype(int)),
                          marker_id=("marker", labels[:, 1].astype(int)))
            data = {"measured_mm": (("state", "marker", "axis"), measured),
                    "initial_mm": (("marker", "axis"), f["markers/initial_mm"][:])}
            for name, d in f["points"].items():
                v = d[:]
                data[name] = ("point", v.astype(str) if v.dtype.kind == "S" else v)
            if "sim/displacement_mm" in f:
                data["displacement_mm"] = (("point", "state", "marker", "axis"), f["sim/displacement_mm"][:])
            targets = [t for t in f["errors"] if "rms_mm" in f["errors"][t]] if "errors" in f else []
            if targets:
                coords["target"] = targets
                for key in ("rms_mm", "max_mm"):
                    data[key] = (("target", "point"), np.stack([f[f"errors/{t}/{key}"][:] for t in targets]))
                for key in ("marker_rms_mm", "force_rms_N", "chi2"):      # measured forces: the misfit's parts
                    if all(key in f[f"errors/{t}"] for t in targets):
                        data[key] = (("target", "point"), np.stack([f[f"errors/{t}/{key}"][:] for t in targets]))
            if "forces" in f:
                coords["force_time_s"] = f["forces/times_s"][:]
                coords["record"] = [x.decode() for x in f["forces/series"][:]]
                data["measured_force_N"] = (("force_time_s", "record"), f["forces/measured_N"][:])
                if "sim/force_N" in f:
                    data["force_N"] = (("point", "force_time_s", "record"), f["sim/force_N"][:])
            attrs = {k: _text(v) if not isinstance(v, np.ndarray) else v.tolist() for k, v in f.attrs.items()}
    ds = xr.Dataset(data, coords=coords, attrs=attrs)
    ds["time_s"].attrs.update(long_name="the data file's nominal time of each frame", units="s")
    ds["status"].attrs.update(meaning="0 pending, 1 ok, 2 unstable, 3 rejected")
    return ds


def best_fits(path) -> dict:
    """``{target: pandas.DataFrame}`` of a finished result's top grid points (``/best``), rank 0
    first: rms_mm, max_mm (with measured forces the combined misfit, and marker_rms_mm, force_rms_N,
    chi2), the grid index and the parameters (a joint fit's per-trial offsets as
    ``offset_mm_<trial>`` columns). Raises ResultFileError as :func:`open_result`."""
    import pandas as pd

    from sweep.engine.storage import ResultFileError, open_finished, read_guard

    out = {}
    with read_guard(path, ResultFileError, "its best fits"):
        with open_finished(path, ResultFileError) as f:
            spec = json.loads(f.attrs["spec_json"])
            names = list(spec["grid_values"])
            trials = spec.get("trials", [])
            for target, g in f["best"].items():
                rms = g["rms_mm"][:]
                keep = np.isfinite(rms)
                cols = {"rms_mm": rms[keep], "max_mm": g["max_mm"][:][keep]}
                for key in ("marker_rms_mm", "force_rms_N", "chi2"):      # measured forces: the misfit's parts
                    if key in g:
                        cols[key] = g[key][:][keep]
                index = g["index"][:][keep]
                if index.ndim == 1:
                    cols["index"] = index
                else:
                    for j, t in enumerate(trials):
                        cols[f"index_{t}"] = index[:, j]
                for nm in names:
                    v = g[nm][:][keep]
                    if v.ndim == 2:
                        for j, t in enumerate(trials):
                            cols[f"{nm}_{t}"] = v[:, j]
                    else:
                        cols[nm] = v.astype(str) if v.dtype.kind == "S" else v
                out[target] = pd.DataFrame(cols)
    return out


def fit_intervals(path):
    """``pandas.DataFrame`` of every stored fit interval of a finished result, one row per
    (target, kind 'grid' | 'refined', parameter): value, lower95, upper95, se (ln units for
    log parameters), log, identified, scatter_factor, and the reason where none was computed
    (a joint fit's per-trial offsets as ``offset_mm_<trial>``). The correlation matrices stay in
    the file (``/best/<target>/interval/correlation``, ``/refined/...``). Files from before
    intervals give an empty frame. Raises ResultFileError as :func:`open_result`."""
    import pandas as pd

    from sweep.engine.fitting import interval_labels, read_interval
    from sweep.engine.storage import ResultFileError, open_finished, read_guard

    rows = []
    with read_guard(path, ResultFileError, "its fit intervals"):
        with open_finished(path, ResultFileError) as f:
            trials = json.loads(f.attrs["spec_json"]).get("trials", [])
            for target in f["best"]:
                for kind, grp in (("grid", "best"), ("refined", "refined")):
                    d = read_interval(f[f"{grp}/{target}"])
                    if d is None:
                        continue
                    if not d["parameters"]:        # nothing fitted: the reason, on a row of its own
                        rows.append(dict(target=target, kind=kind, parameter="", value=np.nan, lower95=np.nan,
                                         upper95=np.nan, se=np.nan, log=False, identified=False,
                                         scatter_factor=np.nan, reason=d["reason"]))
                    for i, n in enumerate(interval_labels(d["parameters"], trials)):
                        rows.append(dict(target=target, kind=kind, parameter=n, value=d["value"][i],
                                         lower95=d["lower95"][i], upper95=d["upper95"][i], se=d["se"][i],
                                         log=bool(d["log"][i]), identified=bool(d["identified"][i]),
                                         scatter_factor=float(d["scatter_factor"]), reason=d["reason"]))
    return pd.DataFrame(rows, columns=["target", "kind", "parameter", "value", "lower95", "upper95", "se", "log",
                                       "identified", "scatter_factor", "reason"])


def fit_table(path) -> str:
    """The text table ``rheosweep table`` prints (best and refined fits with their errors)."""
    from sweep.engine.fitting import fit_table as table

    return table(path)
