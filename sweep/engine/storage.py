"""HDF5 results: one file per sweep, crash-safe, resumable, readable without this package.

Damage is detected, not assumed away: each committed chunk carries a digest
(BLAKE2b-128) of every one of its rows in every per-point dataset (``/chunks/digest``),
the best and refined fits one over their groups (``/final_digest``), and the measured
markers one taken at creation (attribute ``markers_checksum``). A resume verifies them
all and recomputes what no longer matches; ``run_sweep.py check`` reports it.

Crash safety rests on one rule: **after creation the file's structure never changes**.
Every dataset (points, marker displacements, errors, best fits, refined fits) is
created at full size, contiguous and filled, in a temporary file that is then
renamed into place. From then on only raw data is overwritten, so HDF5's metadata
is never rewritten and a ``kill -9`` at any moment leaves a file that opens. A chunk
of points counts as done only when ``/chunks/done[c]`` is set, which happens after
its rows are written and flushed; a chunk killed in flight is recomputed on resume.

Layout (see docs/results.md): attributes on ``/`` (spec, scene, provenance),
``/points/*`` (one (n_points,) dataset per parameter, status, reason, timings),
``/sim/displacement_mm`` (n_points, n_states, n_markers, 2), ``/errors/<target>/{rms_mm,max_mm}``,
``/markers/*``, ``/best/<target>/*``, ``/refined/<target>/*``. A spec with ``store = "errors"``
keeps no ``/sim/displacement_mm`` (the best fits' displacements are recomputed) and stores
reasons as ``/points/reason_code`` (int16) into ``/reasons/text``: 164 instead of 546 bytes
per point for the ultrasonic scene's 10 markers.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import os
import platform
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import NamedTuple

import h5py
import numpy as np

from . import filelock
from .evaluate import STATUS_NAMES
from .model import scene_model

FORMAT = "rheosweep-results"
FORMAT_VERSION = 5        # 2: the spec carries its scene file (scene_source); 3: checksums;
#                           4: refinement status, error estimates, grid-edge flags; 5: the multi-fidelity
#                           grid's datasets, an errors-only chunk's digest covers its reason codes and the
#                           table rows they use (format 4: every point's text, 240 bytes a point)
READABLE_VERSIONS = (2, 3, 4, 5)   # what table, analyze, verdict ... read (older ones lack only additions)
#: the formats whose checksums ``check`` verifies (each by its own digest of the chunks)
VERIFIABLE_VERSIONS = (4, 5)
REASON_LEN = 240
SLAB = 65536
#: rows of the reason table of an errors-only file (``store = "errors"``)
MAX_REASONS = 1024


def stored_targets(spec) -> list:
    """The targets whose per-point errors a result file stores (``/errors/<target>``): every
    single-offset target; the published one (a subset of markers) only where the displacements
    it is computed from are not stored."""
    pub = spec.scene.scene.published
    return [t for t in targets_of(spec) if t != "joint" and not (
        pub is not None and t == pub["target"] and spec["store"] == "displacements")]


#: the parts of a combined misfit stored beside rms_mm where a scene has measured forces
FORCE_PARTS = ("marker_rms_mm", "force_rms_N", "chi2")


def _force_fit_datasets(g, rows: int, fd, target, spec) -> None:
    """A best or refined fit group's force datasets (a scene with measured forces)."""
    if fd is None or target not in _force_targets(spec):
        return
    _filled(g, "force_N", (rows,) + fd.measured_N.shape, np.float64, np.nan).attrs["meaning"] = \
        "the fit's force of each measured record (N, > 0 pressing), at /forces/times_s"
    for nm, what in zip(FORCE_PARTS, ("RMS of the marker residuals alone (mm)", "RMS of the force residuals (N), "
                                      "each load's mesh scale profiled out (its readings and one prior residual)",
                                      "sum of every residual squared over its own reading error squared")):
        _filled(g, nm, (rows,), np.float64, np.nan).attrs["meaning"] = what


def _force_targets(spec) -> list:
    """The targets whose misfit takes the measured forces: each trial's and the joint ones."""
    return [t for t in targets_of(spec) if t.startswith("trial_") or t in ("joint", "joint_same_offset")]


class ResultFileError(ValueError):
    """A result file that does not fit the request (other spec, not a sweep result, ...)."""


def provenance(argv=None) -> dict:
    import joblib
    import numba
    import scipy

    import kernels

    here = Path(__file__).resolve().parent
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                                cwd=here, timeout=5).stdout.strip() or "none"
        st = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True,
                            text=True, cwd=here, timeout=5)
        dirty = ("yes" if st.stdout.strip() else "no") if st.returncode == 0 else "unknown"
    except (OSError, subprocess.SubprocessError):
        commit, dirty = "none", "unknown"
    return dict(package_version=kernels.__version__, git_commit=commit, git_uncommitted_changes=dirty,
                library_versions=json.dumps(dict(numpy=np.__version__, scipy=scipy.__version__,
                                                 numba=numba.__version__, h5py=h5py.__version__,
                                                 joblib=joblib.__version__,
                                                 python=platform.python_version())),
                command_line=" ".join(sys.argv if argv is None else argv),
                machine=f"{platform.platform()} / {os.cpu_count()} cpus",
                created=time.strftime("%Y-%m-%dT%H:%M:%S%z"))


def targets_of(spec) -> list:
    """Ranking targets: each trial, and jointly (shared material, per-trial offsets) with several."""
    t = [f"trial_{x}" for x in spec["trials"]]
    if len(spec["trials"]) > 1:
        t += ["joint_same_offset", "joint"]
    pub = scene_model(spec["scene_source"]).scene.published
    if pub is not None and pub["trial"] in spec["trials"]:
        t += [pub["target"]]
    return t


def target_words(target: str, scene=None) -> str:
    """What a ranking target fits, in words (the summary's and the table's legend)."""
    if target.startswith("trial_"):
        return f"trial {target[6:]} alone"
    if target == "joint":
        return "all trials, one material, each trial its own load offset"
    if target == "joint_same_offset":
        return "all trials, one material and one load offset"
    pub = scene.scene.published if scene is not None else None
    if pub is not None and target == pub["target"]:
        return (f"the paper's comparison: trial {pub['trial']}, markers "
                f"{', '.join(map(str, pub['markers']))} only")
    return target


def _filled(g, name, shape, dtype, fill):
    d = g.create_dataset(name, shape=shape, dtype=dtype, fillvalue=fill, track_times=False)
    n = shape[0] if shape else 0
    # allocate by writing (no later metadata change); an explicit array, because h5py's
    # broadcast of a scalar into a multi-dimensional slab is ~3000x slower
    slab = np.full((min(SLAB, max(n, 1)),) + tuple(shape[1:]), fill, dtype=dtype)
    for a in range(0, max(n, 1), SLAB):
        b = min(a + SLAB, n)
        d[a:b] = slab[:b - a]
    return d


class Layout(NamedTuple):
    """The shape of a result file: every dataset's size follows from it."""

    n_points: int
    chunk_size: int          # points per chunk (task and commit)
    n_chunks: int
    labels: np.ndarray       # (n_obs, 2) (trial, marker) of every marker column
    n_states: int            # compared frames
    n_obs: int               # marker columns
    top_k: int               # best grid points kept per target
    starts: int              # refinement rows per target (at least 1)
    names: list              # the swept parameters, in grid order


def create(path, spec, scene, points: dict, argv=None, chunk_size=None, chunk_reason="") -> None:
    """Create the full result file for ``spec`` atomically (temp file + rename), committed in
    chunks of ``chunk_size`` points (default the spec's; :func:`sweep.engine.choices.choose_chunk`)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".creating")
    P = spec.n_points()
    cs = int(spec["chunk_size"] if chunk_size is None else chunk_size)
    n_chunks = -(-P // cs)
    labels = np.array(scene.labels())
    n_states, n_obs = len(scene.state_names), len(labels)
    lay = Layout(n_points=P, chunk_size=cs, n_chunks=n_chunks, labels=labels, n_states=n_states, n_obs=n_obs,
                 top_k=spec["top_k"], starts=max(spec["refine"]["starts"], 1), names=list(points))
    # room for it first: HDF5 meeting a full disk mid-creation fails to close the file, and h5py
    # then crashes (a segmentation fault) freeing its objects
    need = estimated_bytes(spec, points, lay)
    try:
        free = shutil.disk_usage(path.parent).free
    except OSError:
        free = None
    if free is not None and free < need:
        raise ResultFileError(f"cannot create {path}: it needs about {need / 1e6:.1f} MB and its file system "
                              f"has {free / 1e6:.1f} MB free; free some space or choose another --out")
    try:
        _create(tmp, spec, scene, points, lay, argv, chunk_reason)
    except BaseException as exc:
        tmp.unlink(missing_ok=True)       # a half-written temporary is never left behind
        if isinstance(exc, (OSError, RuntimeError)):     # RuntimeError: HDF5's close after a failed write
            raise ResultFileError(f"cannot create {path}: {_os_reason(exc)}") from None
        raise
    os.replace(tmp, path)


def estimated_bytes(spec, points, lay: "Layout") -> int:
    """Bytes a result file of ``spec`` takes (every dataset is allocated at creation), with a
    margin for HDF5's metadata and the attributes."""
    P, n_chunks, n_states, n_obs, k, starts = (lay.n_points, lay.n_chunks, lay.n_states, lay.n_obs, lay.top_k,
                                               lay.starts)
    n_par = len(points)
    par = sum(64 if points[n].dtype == object else 8 for n in points)
    row = par + 1 + 8 * 6 + 1 + (2 if spec["store"] == "errors" else REASON_LEN) \
        + 16 * len(stored_targets(spec)) + (n_states * n_obs * 16 if spec["store"] == "displacements" else 0) \
        + (17 if spec.data.get("grid_level") else 0)      # the multi-fidelity grid's three datasets
    n_tr = len(spec["trials"])
    per_target = k * (8 * n_tr + 16 + n_states * n_obs * 16 + n_par + par + 8 * n_tr) \
        + starts * (8 * 4 + 1 + 8 + 8 * n_tr + 2 * n_states * n_obs * 16 + n_par + par + 8 * n_tr)
    total = P * row + n_chunks * (1 + DIGEST_LEN) + len(targets_of(spec)) * per_target \
        + (MAX_REASONS * REASON_LEN if spec["store"] == "errors" else 0) + 4 * n_states * n_obs * 16
    return int(total * 1.02) + (1 << 20)


def one_line(exc, n: int = 200) -> str:
    """An exception's message on one line, at most ``n`` characters (HDF5's span lines)."""
    return " ".join(str(exc).split())[:n]


def _os_reason(exc) -> str:
    """The cause of an OSError (or HDF5's RuntimeError around one) in one short line: HDF5's own
    messages span lines and carry buffers, offsets and times."""
    if getattr(exc, "strerror", None):
        return exc.strerror
    text = str(exc)
    at = text.find("error message = '")
    if at >= 0:
        return text[at + 17:].split("'", 1)[0]
    return " ".join(text.split())[:200]


def _create(tmp, spec, scene, points, lay: "Layout", argv, chunk_reason):
    P, cs, n_chunks, labels, n_states, n_obs, k, starts, names = lay
    with h5py.File(tmp, "w", track_order=True) as f:
        f.attrs["format"] = FORMAT
        f.attrs["format_version"] = FORMAT_VERSION
        f.attrs["spec_json"] = spec.canonical
        f.attrs["spec_digest"] = spec.digest
        f.attrs["input_digest"] = spec.input_digest or ""     # a resume of this input takes the stored plan
        f.attrs["scene"] = scene.name
        sdef = scene.scene
        f.attrs["scene_file"] = sdef.path
        f.attrs["scene_toml"] = sdef.source["toml"]
        f.attrs["scene_digest"] = hashlib.sha256(sdef.source["toml"].encode()).hexdigest()
        f.attrs["markers_file"] = sdef.markers_file
        f.attrs["markers_digest"] = sdef.data_digest()
        if sdef.forces is not None:
            f.attrs["forces_digest"] = hashlib.sha256(sdef.source["files"].get(sdef.forces.file_name, "")
                                                      .encode()).hexdigest()
        f.attrs["scene_json"] = json.dumps(dict(obj=sdef.obj, hypotheses={
            h.name: dict(default=h.default, doc=h.doc, unit=h.unit, bounds=h.bounds, choices=h.choices)
            for h in scene.hypotheses}, state_names=scene.state_names), default=str)
        f.attrs["model"] = spec["model"]
        f.attrs["form"] = spec["form"]
        f.attrs["form_reason"] = spec["form_reason"]
        f.attrs["kinematics"] = spec.data.get("kinematics_used", "small")
        f.attrs["kinematics_reason"] = spec.data.get("kinematics_reason") or "small strain (the default)"
        f.attrs["mesh_reason"] = spec["mesh_reason"]
        f.attrs["dt_reason"] = spec["dt_reason"]
        f.attrs["gravity_reason"] = spec.data.get("gravity_reason", "")
        for key in ("mesh_estimate", "time_estimate", "force_mesh_error"):
            f.attrs[key] = json.dumps(spec.data.get(key))
        f.attrs["warnings"] = json.dumps(spec["warnings"])
        f.attrs["time_integration"] = spec["time_integration"]
        f.attrs["integration"] = spec.data.get("integration", spec["time_integration"])
        f.attrs["integration_reason"] = spec.data.get("integration_reason", "")
        f.attrs["dt_fraction"] = spec["dt_fraction"]
        f.attrs["n_points"] = P
        f.attrs["chunk_size"] = cs
        f.attrs["chunk_reason"] = chunk_reason or f"{cs} points per task"
        f.attrs["units"] = "lengths and displacements mm, moduli Pa, viscosities Pa s, times s"
        for key, val in provenance(argv).items():
            f.attrs[key] = val
        for key, val in spec["hypotheses"].items():
            f.attrs[f"hypothesis.{key}"] = val
        g = f.create_group("points")
        for nm in names:            # from the grid's axes, a slab at a time (never the whole grid)
            text = points[nm].dtype == object
            d = g.create_dataset(nm, shape=(P,), dtype="S64" if text else np.float64, track_times=False)
            for a in range(0, P, SLAB):
                col = spec.points_at(slice(a, min(a + SLAB, P)))[nm]
                d[a:a + col.size] = col.astype("S64") if text else col
        st = _filled(g, "status", (P,), np.int8, 0)
        st.attrs["names"] = ",".join(STATUS_NAMES)
        if spec["store"] == "errors":
            # a short code per point into a table of the distinct reasons (240 bytes per point
            # would be most of the file); the table is preallocated like everything else
            _filled(g, "reason_code", (P,), np.int16, 0).attrs["meaning"] = \
                "row of /reasons/text (0: no reason, the point is ok)"
            _filled(f.create_group("reasons"), "text", (MAX_REASONS,), f"S{REASON_LEN}", b"").attrs["note"] = \
                (f"the distinct reasons of the points not ok, in the order first met; row {MAX_REASONS - 1} "
                 "stands for any further one (evaluate the point again for its own)")
        else:
            _filled(g, "reason", (P,), f"S{REASON_LEN}", b"")
        _filled(g, "seconds", (P,), np.float64, np.nan)
        _filled(g, "dt", (P,), np.float64, np.nan)
        _filled(g, "n_steps", (P,), np.int64, 0)
        it = _filled(g, "integrator", (P,), np.int8, -1)
        it.attrs["names"] = "rk4,exact"
        _filled(g, "crosscheck_mm", (P,), np.float64, np.nan)
        _filled(g, "mesh_error_mm", (P,), np.float64, np.nan).attrs["meaning"] = \
            ("estimated marker discretization error (mm): the sweep's relative mesh error (spec mesh_estimate) "
             "x the point's largest compared marker displacement; NaN where not estimated")
        _filled(g, "time_error_mm", (P,), np.float64, np.nan).attrs["meaning"] = \
            ("estimated marker error of the time integration (mm): the sweep's relative RK4 error (spec "
             "time_estimate) x the point's largest compared displacement; 0 exact in time; NaN not estimated")
        if spec.data.get("grid_level"):          # the multi-fidelity grid (sweep.engine.fidelity)
            _filled(g, "budget_mesh", (P,), np.uint8, 0).attrs["meaning"] = \
                ("1: the point was computed on the budget mesh (spec mesh_estimate's level), 0: on the grid's "
                 "coarser mesh (spec grid_level); its error interval did not reach any target's top-k")
            _filled(g, "grid_interval_mm", (P,), np.float64, np.nan).attrs["meaning"] = \
                ("error interval of the grid-mesh point (mm): how far a compared marker may move between the grid "
                 "and the budget mesh, the sum of both meshes' mesh and time estimates at the point")
            _filled(g, "grid_shift_mm", (P,), np.float64, np.nan).attrs["meaning"] = \
                ("for a point re-evaluated on the budget mesh, the largest change of a target's metric from its "
                 "grid-mesh value (mm), checked against its interval; NaN: not re-evaluated")
        gc = f.create_group("chunks")
        _filled(gc, "done", (n_chunks,), np.int8, 0)
        _filled(gc, "digest", (n_chunks,), f"S{DIGEST_LEN}", b"")
        sim = f.create_group("sim")
        sim.attrs["store"] = spec["store"]
        if spec["store"] == "displacements":
            _filled(sim, "displacement_mm", (P, n_states, n_obs, 2), np.float64, np.nan)
        fd = scene.forces
        if fd is not None:
            n_ft, n_s = fd.measured_N.shape
            if spec["store"] == "displacements":
                _filled(sim, "force_N", (P, n_ft, n_s), np.float64, np.nan).attrs["meaning"] = \
                    ("the force each measured record's indenter presses into the object with (N, > 0 pressing; "
                     "2D: on the slice's thickness), at /forces/times_s")
            gf = f.create_group("forces")
            gf.create_dataset("times_s", data=fd.times_s, track_times=False)
            gf.create_dataset("measured_N", data=fd.measured_N, track_times=False).attrs["meaning"] = \
                "the load cell's readings (N, > 0 pressing), NaN where a record has none"
            gf.create_dataset("series", data=np.array([f"{t}:{ld}" for t, ld in fd.series], dtype="S128"),
                              track_times=False).attrs["meaning"] = "trial:load of each record (column)"
            gf.attrs["sigma_N"] = fd.sigma_N
            gf.attrs["weight_mm_per_N"] = scene.force_weight()
            gf.attrs["meaning"] = ("with measured forces, every rms_mm and max_mm of /errors, /best and /refined "
                                   "is the combined misfit: each force residual (each load's mesh scale factor "
                                   "profiled out with its prior, one more residual per load) times weight_mm_per_N "
                                   "(sigma_marker / sigma_force) beside the marker residuals (mm), so rms_mm = "
                                   "sigma_marker sqrt(chi2 / n_residuals); marker_rms_mm, force_rms_N and chi2 give "
                                   "the parts")
        m = f.create_group("markers")
        m.create_dataset("labels", data=labels, track_times=False)
        m.create_dataset("measured_mm", data=scene.measured(), track_times=False)
        m.attrs["state_names"] = ",".join(scene.state_names)
        m.create_dataset("initial_mm", data=scene.initial_positions_mm(
            dict(scene.defaults(), **spec["hypotheses"])), track_times=False).attrs["note"] = \
            "initial positions in the object frame at the spec's fixed (or default) hypotheses, each trial's at " \
            "its own set-up ([trials.N])"
        m.create_dataset("nominal_times_s", data=scene.scene.markers.nominal_times_s, track_times=False)
        m.attrs["compared_trials"] = json.dumps(spec["trials"])
        m.attrs["compared_markers"] = json.dumps(spec["markers"])
        pub = scene.scene.published
        if pub is not None:
            rep = pub["errors"]
            keys = sorted(rep)
            m.create_dataset("paper_reported_labels", data=np.array(keys), track_times=False)
            d = m.create_dataset("paper_reported_abs_error_mm", data=np.array([rep[k] for k in keys]),
                                 track_times=False)
            d.attrs["source"] = pub["source"]
        e = f.create_group("errors")
        for t in stored_targets(spec):
            ge = e.create_group(t)
            _filled(ge, "rms_mm", (P,), np.float64, np.nan)
            _filled(ge, "max_mm", (P,), np.float64, np.nan)
            if fd is not None and t in _force_targets(spec):
                for nm in FORCE_PARTS:
                    _filled(ge, nm, (P,), np.float64, np.nan)
        b = f.create_group("best")
        r = f.create_group("refined")
        n_tr = len(spec["trials"])
        for t in targets_of(spec):
            gb = b.create_group(t)
            multi = t == "joint"
            _filled(gb, "index", (k, n_tr) if multi else (k,), np.int64, -1)
            _filled(gb, "rms_mm", (k,), np.float64, np.nan)
            _filled(gb, "max_mm", (k,), np.float64, np.nan)
            _filled(gb, "marker_error_mm", (k, n_states, n_obs, 2), np.float64, np.nan)
            _force_fit_datasets(gb, k, fd, t, spec)
            _edge_dataset(gb, k, names)
            for nm in names:
                dt = "S64" if points[nm].dtype == object else np.float64
                shape = (k, n_tr) if (multi and nm == "offset_mm") else (k,)
                _filled(gb, nm, shape, dt, b"" if dt == "S64" else np.nan)
            gr = r.create_group(t)
            _filled(gr, "rms_mm", (starts,), np.float64, np.nan)
            _filled(gr, "max_mm", (starts,), np.float64, np.nan)
            _filled(gr, "nfev", (starts,), np.int64, 0)
            _filled(gr, "njev", (starts,), np.int64, 0)
            st_r = _filled(gr, "status", (starts,), np.int8, -2)
            st_r.attrs["meaning"] = ("scipy.optimize.least_squares status: 0 stopped at the evaluation cap, "
                                     "1 gtol, 2 ftol, 3 xtol, 4 ftol and xtol; 5 the optimiser ended above its "
                                     "grid start, which is kept; -2 not refined")
            _filled(gr, "optimality", (starts,), np.float64, np.nan).attrs["meaning"] = \
                "inf-norm of the final projected gradient of the cost, parameters scaled to [0, 1]"
            _filled(gr, "refused", (starts,), np.int64, 0).attrs["meaning"] = \
                ("points of the refinement the engine refused (no solution, or rejected): its trial steps and "
                 "Jacobian steps into them; a fit that stops next to them sits at that region's edge")
            _filled(gr, "start_index", (starts, n_tr) if multi else (starts,), np.int64, -1)
            _filled(gr, "marker_error_mm", (starts, n_states, n_obs, 2), np.float64, np.nan)
            _filled(gr, "displacement_mm", (starts, n_states, n_obs, 2), np.float64, np.nan)
            _force_fit_datasets(gr, starts, fd, t, spec)
            _edge_dataset(gr, starts, names)
            for nm in names:
                dt = "S64" if points[nm].dtype == object else np.float64
                shape = (starts, n_tr) if (multi and nm == "offset_mm") else (starts,)
                _filled(gr, nm, shape, dt, b"" if dt == "S64" else np.nan)
        f.create_dataset("complete", data=np.int8(0), track_times=False)
        f.create_dataset("final_digest", data=np.bytes_(b""), dtype=f"S{DIGEST_LEN}", track_times=False)
        _dimension_scales(f, P)
        f.attrs["markers_checksum"] = measured_digest(f)
        f.attrs["attrs_checksum"] = attrs_digest(f)        # the last attribute written


#: the NAME netCDF-4 gives a dimension that is not a variable (a dimension scale with no data)
NETCDF_DIMENSION = "This is a netCDF dimension but not a netCDF variable."


def _dimension_scales(f: h5py.File, P: int) -> None:
    """Named dimensions (HDF5 dimension scales at the root, netCDF-4's convention for a
    dimension without data: they take no space) attached to the per-point, per-frame and
    per-marker datasets, so that netCDF and xarray tools (``xarray.open_dataset(path,
    engine="h5netcdf", group="points")``) see ``point``, ``state``, ``marker``, ``axis`` (and
    ``trial_marker``, the two columns of ``/markers/labels``) instead of phony dimensions. Made at creation, before the file is renamed into place."""
    meas = f["markers/measured_mm"]
    n_states, n_obs, n_axes = meas.shape
    sizes = {"point": P, "state": n_states, "marker": n_obs, "axis": n_axes, "trial_marker": 2}
    for name, n in sizes.items():
        d = f.create_dataset(name, shape=(n,), dtype="f4", track_times=False)
        d.make_scale(f"{NETCDF_DIMENSION}{n:10d}")

    def attach(ds, dims):
        if ds.ndim >= len(dims) and all(ds.shape[i] == sizes[d] for i, d in enumerate(dims)):
            for i, d in enumerate(dims):
                ds.dims[i].attach_scale(f[d])

    for grp in ("points", "errors"):
        f[grp].visititems(lambda n, obj: attach(obj, ("point",)) if isinstance(obj, h5py.Dataset) else None)
    if "displacement_mm" in f["sim"]:
        attach(f["sim/displacement_mm"], ("point", "state", "marker", "axis"))
    attach(meas, ("state", "marker", "axis"))
    attach(f["markers/initial_mm"], ("marker", "axis"))
    attach(f["markers/labels"], ("marker", "trial_marker"))
    attach(f["markers/nominal_times_s"], ("state",))


def _edge_dataset(g, rows, names):
    d = _filled(g, "on_edge", (rows, len(names)), np.int8, 0)
    d.attrs["parameters"] = ",".join(names)
    d.attrs["meaning"] = ("-1: the fit sits on the grid's lower edge of that parameter (extend the axis below), "
                          "+1: on its upper edge (extend it above), 2: per-trial offsets on both edges, 0: inside "
                          "or not a swept continuous axis")
    return d


def check_matches(path, spec) -> None:
    """Raise ResultFileError unless ``path`` is a sweep result of exactly ``spec``."""
    try:
        with h5py.File(path, "r") as f:
            fmt = f.attrs.get("format")
            version = f.attrs.get("format_version")
            digest = f.attrs.get("spec_digest")
    except (OSError, KeyError, RuntimeError, ValueError) as exc:
        raise ResultFileError(f"{path} is not a readable HDF5 file (not a sweep result, or its structure is "
                              f"damaged: {one_line(exc)}); it is not overwritten: choose another --out") from None
    if fmt != FORMAT:
        raise ResultFileError(f"{path} is not a sweep result file (format {fmt!r})" if fmt is not None else
                              f"{path} is not a sweep result file, or its attributes are damaged (no 'format' "
                              "attribute)")
    if version != FORMAT_VERSION:
        raise ResultFileError(f"{path} was written by another version of this engine (result format "
                              f"{version}, this one reads {FORMAT_VERSION}): rerun its sweep into a new file")
    if digest != spec.digest:
        raise ResultFileError(
            f"{path} holds a different sweep (spec digest {str(digest)[:12]} != {spec.digest[:12]}); "
            "it is not overwritten: choose another --out, or delete it yourself")


def creating_path(path) -> Path:
    """The temporary a run creates ``path`` in (renamed into place when whole)."""
    path = Path(path)
    return path.with_name(path.name + ".creating")


def refuse_odd_paths(path, error=None, result_too: bool = True) -> None:
    """``error`` (default :class:`ResultFileError`) in one line where the result ``path`` (with
    ``result_too``), its lock file or its creation temporary is there but is no regular file (a
    directory, a FIFO, a device): looked at with ``stat`` before anything opens it (opening a
    FIFO blocks for ever; HDF5 and ``flock`` on a directory give tracebacks or a false 'intact')."""
    error = ResultFileError if error is None else error
    kind = filelock.path_kind(path) if result_too else None
    if kind:
        raise error(f"{path} is {kind}, not a sweep result file")
    for sib, what in ((filelock.lock_path(path), "lock file"), (creating_path(path), "creation temporary")):
        kind = filelock.path_kind(sib)
        if kind:
            raise error(f"{sib}, the {what} of {Path(path).name}, is {kind} (the engine writes only a "
                        f"regular file there): no run can use {Path(path).name} while it is there; move it away")


def open_finished(path, error=ValueError) -> h5py.File:
    """Open a finished sweep result for reading, or raise ``error`` saying what it is instead
    (one line; also where its attributes, markers or fits no longer match their checksums, or a
    part every reader needs is missing: :func:`finished_damage`)."""
    refuse_odd_paths(path, error)
    if not Path(path).exists():
        raise error(f"{path} does not exist")
    busy = filelock.holder(path)
    if busy:
        raise error(f"{path} is being written by a run that has not finished ({busy}); wait for it")
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise error(f"{path} is not a readable HDF5 file (not a sweep result, or damaged: {one_line(exc)})") from None
    try:
        fmt, version = f.attrs.get("format"), f.attrs.get("format_version")
        complete = int(f["complete"][()]) if "complete" in f else None
    except (OSError, KeyError, RuntimeError, ValueError, TypeError) as exc:
        f.close()
        raise error(f"{path} is damaged: its format attributes or completion flag cannot be read "
                    f"({type(exc).__name__}: {one_line(exc, 160)}); `run_sweep.py check {path}` reports what") from None
    if fmt != FORMAT:
        f.close()
        raise error(f"{path} is not a sweep result file")
    if version not in READABLE_VERSIONS:
        f.close()
        raise error(f"{path} was written by another version of this engine (result format {version}, this "
                    f"one reads {', '.join(map(str, READABLE_VERSIONS))}): rerun its sweep into a new file")
    if complete != 1:
        f.close()
        raise error(f"{path} is an unfinished sweep: rerun its command to finish it first")
    damage = finished_damage(f)
    if damage:
        f.close()
        raise error(f"{path} is damaged: {damage}; nothing was read from it (`run_sweep.py check {path}` "
                    "reports what is damaged; rerun its sweep's command to recompute what can be)")
    return f


#: what every reader of a finished file needs (attributes, datasets and groups)
FINISHED_ATTRS = ("spec_json", "n_points", "chunk_size", "scene")
FINISHED_PARTS = ("points/status", "markers/labels", "markers/measured_mm", "best", "refined", "complete")


def finished_damage(f: h5py.File) -> str | None:
    """What a finished file lacks or no longer matches (its attributes, markers, fits: the cheap
    checksums, not the per-point chunks ``check`` verifies), in words, or None where it is whole."""
    version = f.attrs.get("format_version")
    current = version in VERIFIABLE_VERSIONS
    try:
        for key in FINISHED_ATTRS + (("attrs_checksum", "markers_checksum") if current else ()):
            if key not in f.attrs:
                return f"its attribute {key!r} is missing"
        for name in FINISHED_PARTS + (("final_digest", "chunks/done", "chunks/digest") if current else ()):
            if name not in f:
                return f"its {'group' if name in ('best', 'refined') else 'dataset'} /{name} is missing"
        if "attrs_checksum" in f.attrs and attrs_digest(f) != f.attrs["attrs_checksum"]:
            return "its attributes (the spec, the scene, provenance) no longer match their checksum"
        if "markers_checksum" in f.attrs and measured_digest(f) != f.attrs["markers_checksum"]:
            return ("its measured markers (/markers)" + (" or forces (/forces)" if "forces" in f else "")
                    + " no longer match their checksum")
        if "final_digest" in f and final_digest(f) != f["final_digest"][()]:
            return "its best and refined fits (/best, /refined) no longer match their checksum"
        spec = json.loads(f.attrs["spec_json"])
        if not isinstance(spec, dict) or not isinstance(spec.get("grid_values"), dict) \
                or "scene_source" not in spec:
            return "its attribute 'spec_json' (the stored spec) lacks its grid or scene"
    except (OSError, KeyError, RuntimeError, ValueError, TypeError, AttributeError) as exc:
        return f"its HDF5 structure or attributes cannot be read ({type(exc).__name__}: {one_line(exc, 160)})"
    return None


def is_complete(path, spec) -> bool:
    """True if ``path`` is a finished result (best fits written) of exactly ``spec``, intact
    (every checksum verified)."""
    try:
        check_matches(path, spec)
        rep = verify(path)
    except (ResultFileError, OSError, KeyError, RuntimeError, ValueError):
        return False
    return rep["complete"] and rep["markers_ok"] and not rep["damaged"] and rep["final_ok"] is True


@contextlib.contextmanager
def damage_guard(path, broad: bool = False, kinds=None):
    """Turn h5py's errors on a damaged file (bad symbol table, misaligned message, ...) into one
    ResultFileError naming the file. ``broad``: for pure reads of the file, where any error
    (also ValueError, TypeError from garbled attributes) can only mean damage."""
    if kinds is None:
        kinds = (OSError, KeyError, RuntimeError) + ((ValueError, TypeError, AttributeError) if broad else ())
    try:
        yield
    except ResultFileError:
        raise
    except kinds as exc:
        raise ResultFileError(f"{path} is damaged where its data cannot be recovered (its HDF5 structure: "
                              f"{type(exc).__name__}: {one_line(exc)}); move it away and rerun the sweep "
                              "into a new file (`run_sweep.py check` reports what is damaged)") from None


@contextlib.contextmanager
def read_guard(path, error, what: str = "its data"):
    """For the readers of a finished file (``table``, ``verdict``, ``analyze``): any failure of
    reading it (a missing or garbled dataset or attribute, damaged HDF5 structure) becomes one
    ``error`` naming the file and ``what`` was being read; ``error`` itself passes through."""
    try:
        yield
    except (error, ResultFileError):
        raise
    except (OSError, KeyError, RuntimeError, ValueError, TypeError, AttributeError, IndexError) as exc:
        msg = one_line(exc)
        raise error(f"{path} is damaged or incomplete: {what} cannot be read ({type(exc).__name__}"
                    + (f": {msg}" if msg else "") + f"); `run_sweep.py check {path}` reports what is damaged") \
            from None


def done_chunks(path) -> np.ndarray:
    with h5py.File(path, "r") as f:
        return f["chunks/done"][:].astype(bool)


def write_chunk(f: h5py.File, c: int, lo: int, res: dict, errors: dict, names=None, params=None) -> None:
    """Write one chunk's rows, flush, then its digest and done flag, and flush again.
    ``names``: :func:`row_datasets` of ``f`` (walked once per run by the caller, else here).
    ``params``: the chunk's grid points {name: (n,) array} from the spec (what the rows were
    computed at): written over ``/points/<name>`` so that the digest covers the true grid, never a
    damaged copy (a flipped bit in /points/E must not be blessed by a resume's new digest)."""
    hi = lo + len(res["status"])
    rows = _result_rows(f, res, errors)
    if "points/budget_mesh" in f:          # a grid chunk of the multi-fidelity grid: on the grid mesh
        rows["points/budget_mesh"] = np.zeros(hi - lo, np.uint8)
        rows["points/grid_interval_mm"] = res["grid_interval"]
        rows["points/grid_shift_mm"] = np.full(hi - lo, np.nan)
    for nm, col in (params or {}).items():
        d = f[f"points/{nm}"]
        col = np.asarray(col)
        rows[f"points/{nm}"] = col.astype(d.dtype) if d.dtype.kind == "S" else np.asarray(col, dtype=d.dtype)
        if len(col) != hi - lo:
            raise ValueError(f"chunk {c}: {len(col)} grid points for {hi - lo} rows")
    for name, arr in rows.items():
        f[name][lo:hi] = arr
    names = row_datasets(f) if names is None else names
    stored = {n: (rows[n] if n in rows else f[n][lo:hi]) for n in names}   # parameters: from creation
    _commit_chunk(f, c, {n: np.asarray(stored[n], dtype=f[n].dtype) for n in names})


def write_rows(f: h5py.File, c: int, lo: int, hi: int, at, res: dict, errors: dict, shift, names=None) -> None:
    """Write re-evaluated points of chunk ``c`` (rows ``lo:hi``) on the budget mesh: ``at`` (m,) their
    positions in the chunk, ``res``/``errors`` their results, ``shift`` (m,) mm their metrics' change
    from the grid mesh; then the chunk's digest again (its flag stays done)."""
    rows = _result_rows(f, res, errors)
    rows["points/budget_mesh"] = np.ones(len(at), np.uint8)
    rows["points/grid_shift_mm"] = np.asarray(shift, dtype=np.float64)
    names = row_datasets(f) if names is None else names
    stored = {}
    for n in names:
        slab = f[n][lo:hi]
        if n in rows:
            slab[at] = np.asarray(rows[n], dtype=slab.dtype) if slab.dtype.kind != "S" else rows[n]
            f[n][lo:hi] = slab
        stored[n] = slab
    _commit_chunk(f, c, stored)


def _commit_chunk(f, c, stored):
    digest = chunk_digest(c, _digested(f, stored), file_version(f))
    f.flush()
    f["chunks/digest"][c] = digest
    f["chunks/done"][c] = 1
    f.flush()


def _result_rows(f: h5py.File, res: dict, errors: dict) -> dict:
    """{dataset: rows} of evaluated points' results (:func:`~sweep.engine.evaluate.evaluate_points`)
    and their errors per target."""
    rows = {"points/status": res["status"],
            "points/seconds": res["seconds"], "points/dt": res["dt"], "points/n_steps": res["n_steps"],
            "points/integrator": res["integrator"], "points/crosscheck_mm": res["crosscheck"],
            "points/mesh_error_mm": res["mesh_error"], "points/time_error_mm": res["time_error"]}
    if "sim/displacement_mm" in f:
        rows["sim/displacement_mm"] = res["disp_mm"]
    if "points/reason" in f:
        rows["points/reason"] = np.array([s.encode()[:REASON_LEN] for s in res["reason"]], dtype=f"S{REASON_LEN}")
    else:
        rows["points/reason_code"] = reason_codes(f, res["reason"])
    for t, (rms, mx) in errors.items():
        rows[f"errors/{t}/rms_mm"] = rms
        rows[f"errors/{t}/max_mm"] = mx
    for t, parts in res.get("error_parts", {}).items():
        for nm, v in parts.items():
            if f"errors/{t}/{nm}" in f:
                rows[f"errors/{t}/{nm}"] = v
    if "sim/force_N" in f and "force_N" in res:
        rows["sim/force_N"] = res["force_N"]
    return rows


DIGEST_LEN = 32      # hex characters of a BLAKE2b-128 digest


def reason_codes(f: h5py.File, reasons) -> np.ndarray:
    """(n,) int16 rows of ``/reasons/text`` for the reasons (n,) str, adding new ones to the table."""
    table = f["reasons/text"]
    rows = getattr(f, "_reason_rows", None)
    if rows is None:                     # read once per open file (a resume continues its table)
        rows = {t.decode(errors="replace"): i for i, t in enumerate(table[:]) if i == 0 or t}
        f._reason_rows = rows
    uniq, inv = np.unique(np.asarray(reasons, dtype=object).astype(str), return_inverse=True)
    codes = np.empty(uniq.size, dtype=np.int16)
    for k, text in enumerate(uniq):
        text = text[:REASON_LEN]
        if text not in rows and len(rows) < MAX_REASONS - 1:
            table[len(rows)] = text.encode()[:REASON_LEN]
            rows[text] = len(rows)
        codes[k] = rows.get(text, MAX_REASONS - 1) if text else 0
    return codes[inv.reshape(-1)]


def _digested(f: h5py.File, rows: dict, table=None) -> dict:
    """What a chunk's digest covers: its rows, and in an errors-only file the reason table's rows
    its codes use (so that damage to the reason table is caught by the chunks that use it).
    Format 4 resolved every point's code to its text: 240 bytes a point, most of the runner's
    time on a 10-million-point errors-only sweep (7.7 of its 17 s grid); its files are verified
    as they were written."""
    if "points/reason_code" in rows:
        table = f["reasons/text"][:] if table is None else table
        codes = np.asarray(rows["points/reason_code"]).astype(np.int64)
        if file_version(f) < 5:
            rows = dict(rows, **{"reasons/text": table[codes]})
        else:
            used = np.unique(codes)
            rows = dict(rows, **{"reasons/used": used, "reasons/text": table[used]})
    return rows


def row_datasets(f: h5py.File) -> list:
    """Names of every per-point dataset (first axis n_points), in a fixed order: what a
    chunk's digest covers (its parameters, statuses, reasons, timings, displacements, errors)."""
    P = int(f.attrs["n_points"])
    names = []
    for grp in ("points", "sim", "errors"):
        f[grp].visititems(lambda n, obj: names.append(f"{grp}/{n}") if isinstance(obj, h5py.Dataset)
                          and obj.ndim >= 1 and obj.shape[0] == P else None)
    return sorted(names)


def chunk_digest(c: int, rows: dict, version: int = FORMAT_VERSION) -> bytes:
    """Digest of chunk ``c`` from its rows {dataset name: array as stored}: SHA-256 (format 5:
    2.4x BLAKE2b's speed on this machine's SHA instructions, 1.4 against 0.6 GB/s, the runner's
    largest cost on a 10-million-point sweep) or BLAKE2b (format 4), 128 bits either way."""
    h = hashlib.sha256() if version >= 5 else hashlib.blake2b(digest_size=DIGEST_LEN // 2)
    h.update(int(c).to_bytes(8, "little"))
    for name in sorted(rows):
        a = np.ascontiguousarray(rows[name])
        h.update(name.encode())
        h.update(str(a.dtype.str).encode())
        h.update(a.reshape(-1).view(np.uint8) if a.size else b"")        # its bytes, not a copy
    return h.hexdigest()[:DIGEST_LEN].encode()


def file_version(f: h5py.File) -> int:
    """The result format a file was written in (its digests' kind)."""
    return int(f.attrs.get("format_version", FORMAT_VERSION))


def measured_digest(f: h5py.File) -> str:
    """The checksum of the data a file fits: /markers, and /forces where the scene measured forces
    (a file without forces keeps its markers' digest as before)."""
    if "forces" not in f:
        return group_digest(f["markers"])
    attrs = repr(sorted((k, str(v)) for k, v in f["forces"].attrs.items()))      # sigma_N, the weight
    return hashlib.blake2b((group_digest(f["markers"]) + group_digest(f["forces"]) + attrs).encode(),
                           digest_size=DIGEST_LEN // 2).hexdigest()


def group_digest(g: h5py.Group) -> str:
    """Digest of every dataset under ``g`` (names, dtypes, values)."""
    h = hashlib.blake2b(digest_size=DIGEST_LEN // 2)
    items = []
    g.visititems(lambda n, obj: items.append(n) if isinstance(obj, h5py.Dataset) else None)
    for n in sorted(items):
        a = np.ascontiguousarray(g[n][()])
        h.update(n.encode())
        h.update(str(a.dtype.str).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def attrs_digest(f: h5py.File) -> str:
    """Digest of the root attributes (the spec, scene, provenance, ...) but ``attrs_checksum``."""
    h = hashlib.blake2b(digest_size=DIGEST_LEN // 2)
    for name in sorted(f.attrs):
        if name == "attrs_checksum":
            continue
        v = f.attrs[name]
        h.update(name.encode())
        h.update(v.encode("utf-8", "surrogatepass") if isinstance(v, str) else np.asarray(v).tobytes())
    return h.hexdigest()


def final_digest(f: h5py.File) -> bytes:
    """Digest of the best and refined fits (written by the last phase, before ``complete``)."""
    both = (group_digest(f["best"]) + group_digest(f["refined"])).encode()
    return hashlib.blake2b(both, digest_size=DIGEST_LEN // 2).hexdigest().encode()


def verify(path, slab_points: int = 1 << 18) -> dict:
    """Check every checksum of a result file; it is read, never changed.

    Returns {'damaged': [chunk ids whose rows do not match their digest, or whose
    statuses are not ok/unstable/rejected, or whose done flag is damaged], 'flag_damaged': [chunk
    ids whose done flag is neither 0 nor 1, or 0 in a finished file], 'pending': number of chunks
    whose flag is 0, 'n_chunks', 'markers_ok' (the measured
    markers and the root attributes: the spec, scene and provenance), 'final_ok' (None while the
    file is not complete), 'complete', 'complete_flag_ok' (the completion flag is 0 or 1)}.
    Memory is bounded by ``slab_points`` rows at a time.

    Every byte that decides what a resume does is covered: a done flag of 1 holds its chunk to
    the chunk's digest, any other non-zero flag is damage, and a finished file (completion 1)
    with a flag of 0 is damage too; a 0 in an unfinished file only makes the chunk computed again
    (the same rows, as a run killed before it set the flag), the chunk digests cover their rows
    (the grid's parameters too, which a resume rewrites from the spec), and the fits' digest the
    fits.
    """
    with h5py.File(path, "r") as f:
        if "chunks/digest" not in f:
            raise ResultFileError(f"{path} has no checksums (result format {f.attrs.get('format_version')}, "
                                  "before checksums): it cannot be verified")
        flags = f["chunks/done"][:]
        complete_flag = int(f["complete"][()])
        # a done flag is 0 or 1, and a finished file has every chunk done: any other byte there is
        # damage (a chunk whose flag says done is then held to its digest like any other)
        bad_flags = (flags != 0) & (flags != 1)
        if complete_flag == 1:
            bad_flags |= flags == 0
        done = flags != 0
        digests = f["chunks/digest"][:]
        cs, P = int(f.attrs["chunk_size"]), int(f.attrs["n_points"])
        names = row_datasets(f)
        table = f["reasons/text"][:] if "reasons" in f else None
        version = file_version(f)
        damaged = []
        per_slab = max(1, slab_points // cs)
        for c0 in range(0, len(done), per_slab):
            c1 = min(c0 + per_slab, len(done))
            if not done[c0:c1].any():
                continue
            lo, hi = c0 * cs, min(c1 * cs, P)
            block = {n: f[n][lo:hi] for n in names}
            for c in range(c0, c1):
                if not done[c]:
                    continue
                a, b = c * cs - lo, min((c + 1) * cs, P) - lo
                rows = {n: v[a:b] for n, v in block.items()}
                st = rows["points/status"]
                if chunk_digest(c, _digested(f, rows, table), version) != digests[c] or \
                        not np.all((st >= 1) & (st <= 3)):
                    damaged.append(c)
        flag_damaged = np.flatnonzero(bad_flags).tolist()
        damaged = sorted(set(damaged) | set(flag_damaged))
        # the completion flag is 0 or 1 too: another byte there is read as finished, so that the
        # fits are held to their digest (and made again by a resume)
        complete = complete_flag != 0
        markers_ok = measured_digest(f) == f.attrs.get("markers_checksum") and \
            attrs_digest(f) == f.attrs.get("attrs_checksum")
        final_ok = (complete_flag == 1 and final_digest(f) == f["final_digest"][()]) if complete else None
    return dict(damaged=damaged, pending=int((~done).sum()), n_chunks=int(done.size), markers_ok=markers_ok,
                final_ok=final_ok, complete=complete, flag_damaged=flag_damaged,
                complete_flag_ok=complete_flag in (0, 1))


#: what :func:`verify` reads: a file of the current format lacking one is damaged
CHECKED_ATTRS = ("n_points", "chunk_size", "markers_checksum", "attrs_checksum")
CHECKED_PARTS = ("chunks/done", "chunks/digest", "complete", "final_digest", "points/status", "markers",
                 "best", "refined", "points", "sim", "errors")


def check_file(path) -> dict:
    """Verify a result file for ``run_sweep.py check``: :func:`verify`'s report plus 'path',
    'points' and 'spec_name'; ResultFileError for what is not a readable result at all."""
    p = Path(path)
    refuse_odd_paths(p)          # a FIFO, a directory: before anything opens them
    if not p.exists():
        raise ResultFileError(f"{path} does not exist")
    busy = filelock.holder(p)
    if busy:
        raise ResultFileError(f"{path} is being written by a run now ({busy}); check it when that run ends")
    with damage_guard(path, broad=True):
        try:
            with h5py.File(path, "r") as f:
                fmt, version = f.attrs.get("format"), f.attrs.get("format_version")
                P = int(f.attrs["n_points"]) if "n_points" in f.attrs else None
                try:         # a damaged spec is reported by verify() below, with the rest
                    name = json.loads(f.attrs["spec_json"]).get("name")
                except (KeyError, ValueError, AttributeError):
                    name = None
        except OSError as exc:
            raise ResultFileError(f"{path} is not a readable HDF5 file (not a sweep result, or its "
                                  f"structure is damaged: {one_line(exc)})") from None
        if fmt != FORMAT:
            raise ResultFileError(f"{path} is not a sweep result file (format {fmt!r})")
        if version not in VERIFIABLE_VERSIONS:
            raise ResultFileError(f"{path} is result format {version}; only format "
                                  f"{' and '.join(map(str, VERIFIABLE_VERSIONS))} files carry checksums to verify")
        with h5py.File(path, "r") as f:      # what verify reads, named where it is missing
            missing = next((f"attribute {k!r}" for k in CHECKED_ATTRS if k not in f.attrs), None) or \
                next((f"/{n}" for n in CHECKED_PARTS if n not in f), None)
        if missing:
            raise ResultFileError(f"{path} is damaged (or not a whole sweep result): its {missing} is missing; "
                                  "it cannot be verified or resumed: move it away and rerun its sweep into a "
                                  "new file")
        rep = verify(path)
    return dict(rep, path=str(path), points=P, spec_name=name)


def repair(path, damaged: list) -> None:
    """Mark damaged chunks not done (they are recomputed) and the file unfinished (its fits are
    made again); raw data only, the structure is untouched."""
    with h5py.File(path, "r+") as f:
        for c in damaged:
            f["chunks/done"][c] = 0
        f["complete"][()] = 0
        f.flush()


def seal(f: h5py.File) -> None:
    """The last write of a run: the fits' digest, then ``complete``."""
    f["final_digest"][()] = final_digest(f)
    f.flush()
    f["complete"][()] = 1
    f.flush()


def reason_counts(path) -> list:
    """[(reason, count)] of the points not 'ok', most common first."""
    from collections import Counter

    with h5py.File(path, "r") as f:
        st = f["points/status"][:]
        bad = (st != 0) & (st != 1)
        if "points/reason" in f:
            rs = f["points/reason"][:][bad]
        else:                                   # errors-only file: codes into the reason table
            rs = f["reasons/text"][:][f["points/reason_code"][:][bad].astype(np.int64)]
    c = Counter(r.decode(errors="replace") for r in rs)
    return c.most_common()


def status_counts(path) -> dict:
    """{'n_ok', 'n_unstable', 'n_rejected'} of a result file."""
    with h5py.File(path, "r") as f:
        st = f["points/status"][:]
    return dict(n_ok=int(np.sum(st == 1)), n_unstable=int(np.sum(st == 2)), n_rejected=int(np.sum(st == 3)))


def check_writable(path) -> None:
    """Raise ResultFileError (one line: the path and the cause) unless a result can be written there."""
    path = Path(path)
    try:
        kind = "dir" if path.is_dir() else "file" if path.is_file() else "other" if path.exists() else None
    except (OSError, ValueError) as exc:
        raise ResultFileError(f"--out {path}: not a usable path ({getattr(exc, 'strerror', None) or exc})") from None
    if kind == "dir":
        raise ResultFileError(f"--out {path} is a directory; give a file name, e.g. {path / 'sweep.h5'}")
    if kind == "other":
        raise ResultFileError(f"--out {path} is not a regular file (a device, a pipe or a socket)")
    if kind == "file":
        if not os.access(path, os.R_OK | os.W_OK):
            raise ResultFileError(f"--out {path}: the file is not readable and writable by this user")
        return
    parent = path.parent
    for up in [parent, *parent.parents]:          # the nearest existing folder must be a folder
        if up.exists():
            if not up.is_dir():
                raise ResultFileError(f"--out {path}: {up} is a file, not a folder")
            break
    try:
        parent.mkdir(parents=True, exist_ok=True)
        probe = parent / f".{path.name}.probe-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise ResultFileError(f"--out {path}: cannot write in {parent}: {exc.strerror or exc}") from None
