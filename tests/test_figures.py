"""Every figure the commands write reads well: a sensible size (not a strip), a short title in
words with the scene and model below it, axes labelled (with units), tick labels that do not
overlap, fonts of at least 9 pt at the saved size, legends that hide no data and cover no
label, measured and fitted displacements told apart where they coincide, per-marker errors
written, time series from t = 0 along the simulated path, outputs and parameters the data do
not identify marked as such.

The figures are the gallery's (sweep/gallery.py, docs/gallery.md): small sweeps of the ultrasonic
scene (two trials, two states), a lab's creep video (20 frames), a cylinder pushed over 1 s with
a load cell, and a prediction (one grid point, no readings) go through the commands' own
functions (``run``'s plot_best_fits, ``verdict``, ``analyze``, ``demo``); the figures are kept as
they are saved (sweep.plots.record_figures) and inspected after drawing. The analysis commands'
figures (study, hypotheses, identifiability, timeseries, models, reduction; the gallery's
``--all``) are drawn by their plotting functions on small synthetic inputs and held to the same
checks.
"""
from itertools import combinations
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from sweep.analyses.sensitivity import morris_figure, no_variance, parameter_label, profiles_figure, sobol_figure
from sweep.engine.model import shipped
from sweep.gallery import FIGURES, draw_all
from sweep.plots import MIN_FONT_PT, OKABE_ITO, TITLE_CHARS

pytestmark = pytest.mark.slow          # the tests here run sweeps (quick loop: -m 'not slow')

#: the PNGs the commands write on the gallery's cases (sweep/gallery.py), relative to its folder
PNGS = tuple(f for f, _, _ in FIGURES)
S, SV, SA = "ultrasonic.png", "ultrasonic_verdict/markers.png", "ultrasonic_analysis"
TIME_SERIES = ("series.png", "forces.png", "predict.png")


@pytest.fixture(scope="module")
def out(tmp_path_factory):
    d = tmp_path_factory.mktemp("figures")
    figs, rep = draw_all(d)
    return d, figs, rep


def _is_colorbar(ax):
    return ax.get_label() == "<colorbar>"


def _has_data(ax):
    return bool(ax.lines or ax.collections or ax.images or ax.patches) and ax.get_visible()


def _data_axes(fig):
    return [ax for ax in fig.axes if not _is_colorbar(ax) and _has_data(ax)]


def _label_of(ax, which):
    """The axis label of ``ax``, or of an axes it shares that axis with (a grid labels its edges)."""
    get = (lambda a: a.get_xlabel()) if which == "x" else (lambda a: a.get_ylabel())
    shared = ax.get_shared_x_axes() if which == "x" else ax.get_shared_y_axes()
    return get(ax) or next((get(a) for a in shared.get_siblings(ax) if get(a)), "")


def _texts(fig):
    return [t for t in fig.findobj(lambda o: hasattr(o, "get_fontsize") and hasattr(o, "get_text"))
            if t.get_visible() and t.get_text().strip()]


def test_every_figure_is_written_and_sized_to_read(out):
    d, figs, _ = out
    assert sorted(figs) == sorted(PNGS), "every PNG the commands write is saved through save_figure"
    assert sorted(p.relative_to(d).as_posix() for p in d.rglob("*.png")) == sorted(PNGS)
    for name in PNGS:
        png = d / name
        assert png.stat().st_size > 0, name
        w, h = Image.open(png).size
        assert 400 <= w <= 4000 and 400 <= h <= 4000, (name, w, h)
        assert max(w / h, h / w) < 4, f"{name} is a strip: {w} x {h}"


def test_every_data_axes_has_labels_and_every_figure_titles(out):
    _, figs, _ = out
    for name, fig in figs.items():
        axes = _data_axes(fig)
        assert axes, name
        for ax in axes:
            where = f"{name}, axes {ax.get_title()!r}"
            if ax.images:                    # a heat map: its ticks name rows and columns
                assert all(t.get_text() for t in ax.get_xticklabels()), where
                assert _label_of(ax, "x") and _label_of(ax, "y"), where
                rows = [a for a in ax.get_shared_y_axes().get_siblings(ax)
                        if all(t.get_text() and t.get_visible() for t in a.get_yticklabels())]
                assert rows, f"{where}: no labelled rows"
                continue
            assert _label_of(ax, "x"), f"{where}: no x label"
            assert _label_of(ax, "y"), f"{where}: no y label"
        for cax in (a for a in fig.axes if _is_colorbar(a)):
            assert cax.get_ylabel() or cax.get_xlabel(), f"{name}: a colour bar without a label"
        sup = fig._suptitle.get_text() if fig._suptitle is not None else ""
        titled = [ax for ax in axes if ax.get_title()]
        assert sup or len(titled) == len(axes), f"{name}: untitled axes and no figure title"
        assert titled or sup, name


def test_tick_labels_do_not_overlap_and_every_figure_uses_9pt_or_more(out):
    _, figs, _ = out
    for name, fig in figs.items():
        r = fig.canvas.get_renderer()
        for ax in fig.axes:
            for axis in (ax.xaxis, ax.yaxis):
                boxes = [t.get_window_extent(r) for t in axis.get_ticklabels(which="both")
                         if t.get_visible() and t.get_text()]
                for a, b in combinations(boxes, 2):
                    assert a.intersection(a, b) is None or a.intersection(a, b).width * \
                        a.intersection(a, b).height < 1.0, f"{name}: tick labels overlap ({ax.get_title()!r})"
        small = [(t.get_text(), t.get_fontsize()) for t in _texts(fig) if t.get_fontsize() < MIN_FONT_PT]
        assert not small, f"{name}: text under {MIN_FONT_PT} pt: {small[:5]}"


def _points_px(ax, r):
    """Display coordinates of what ``ax`` shows: line vertices, scatter points, both ends of every
    arrow, the centres of small patches (markers' circles, not the shading behind a whole phase)."""
    from matplotlib.quiver import Quiver

    pts = [ln.get_transform().transform(ln.get_xydata()) for ln in ax.lines if ln.get_visible()
           and len(ln.get_xydata())]
    for c in ax.collections:
        off = np.asarray(c.get_offsets())
        if not (len(off) and c.get_visible()):
            continue
        pts.append(c.get_offset_transform().transform(off))
        if isinstance(c, Quiver) and c.scale_units == "xy":
            tips = off + np.column_stack([c.U, c.V]) / c.scale
            pts.append(c.get_offset_transform().transform(tips))
    frame = ax.get_window_extent(r)
    for p in ax.patches:
        b = p.get_window_extent(r)
        if p.get_visible() and b.width < frame.width / 4 and b.height < frame.height / 4:
            pts.append(np.array([[0.5 * (b.x0 + b.x1), 0.5 * (b.y0 + b.y1)]]))
    pts = np.vstack(pts) if pts else np.empty((0, 2))
    return pts[np.isfinite(pts).all(axis=1)]


def test_legends_exist_for_several_series_and_hide_no_data(out):
    _, figs, _ = out
    for name, fig in figs.items():
        r = fig.canvas.get_renderer()
        data = _data_axes(fig)
        for leg in fig.legends:              # a figure legend sits outside every map
            box = leg.get_window_extent(r)
            for ax in data:
                assert not box.overlaps(ax.get_window_extent(r)), f"{name}: figure legend over an axes"
        for ax in data:
            labelled = ax.get_legend_handles_labels()[1]          # the series given a label
            leg = ax.get_legend()
            if len(labelled) >= 2:
                assert leg is not None or fig.legends, f"{name}: {len(labelled)} series, no legend"
            if leg is None:
                continue
            box = leg.get_window_extent(r).shrunk(0.98, 0.98)
            frame = ax.get_window_extent(r)
            if box.overlaps(frame):          # inside the axes: it may cover no data point
                pts = _points_px(ax, r)
                inside = (pts[:, 0] > box.x0) & (pts[:, 0] < box.x1) & (pts[:, 1] > box.y0) & (pts[:, 1] < box.y1)
                assert not inside.any(), f"{name}: legend of {ax.get_title()!r} covers {int(inside.sum())} points"


def test_verdict_figure_and_report_say_what_they_show(out):
    d, figs, rep = out
    fig = figs[SV]
    sup = fig._suptitle.get_text()
    assert "resolution 0.5 mm" in sup and rep["resolution"] == 0.5
    assert fig.legends, "one legend for every map, outside them"
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert any("measured" in t for t in labels) and any("simulated" in t for t in labels)
    assert any("resolution 0.5 mm" in t for t in labels)
    for ax in _data_axes(fig):
        assert "mm" in ax.get_xlabel() and "mm" in ax.get_ylabel()
    text = (d / "ultrasonic_verdict" / "report.md").read_text()
    assert "any point: largest simulated move (mm) |" in text and "resolution 0 mm" not in text
    assert "the larger of |x|, |y| of the simulated displacement" in text


def test_sensitivity_figures_are_grids_with_units(out):
    _, figs, _ = out
    for name in (f"{SA}/sobol.png", f"{SA}/morris.png"):
        fig = figs[name]
        maps = [ax for ax in fig.axes if ax.images]
        assert len(maps) == (2 if "sobol" in name else 1)
        n_out, n_par = maps[0].images[0].get_array().shape
        assert (n_out, n_par) == (11, 6)     # five markers x, y and the fit error; six swept parameters
        cells = [t for t in maps[0].texts if t.get_text()]
        assert len(cells) == n_out * n_par, "every index is written in its cell"
        bars = [a for a in fig.axes if _is_colorbar(a)]
        assert len(bars) == len(maps) and all(b.get_ylabel() for b in bars)
    assert "mm" in [a for a in figs[f"{SA}/morris.png"].axes if _is_colorbar(a)][0].get_ylabel()
    labels = {ax.get_xlabel() for ax in _data_axes(figs[f"{SA}/profiles.png"])} | \
        {ax.get_ylabel() for ax in _data_axes(figs[f"{SA}/profiles.png"])}
    for want in ("E (Pa)", "C_ela (Pa s)", "C_vis (Pa s)", "load offset (mm)", "marker_height_mm (mm)",
                 "nu (Poisson's ratio)"):
        assert want in labels, (want, labels)


def test_parameter_labels_read_units_from_the_engine_and_the_scene():
    us = shipped("ultrasonic")
    assert parameter_label("E", us) == "E (Pa)" and parameter_label("C", us) == "C (Pa s)"
    assert parameter_label("push_depth_mm", us) == "push_depth_mm (mm)"
    assert parameter_label("marker_x_mm", us) == "marker_x_mm (mm)"


def test_time_series_figures_keep_their_legends_beside_the_curves(out):
    _, figs, _ = out
    fig = figs["series.png"]
    series = [ax for ax in _data_axes(fig) if ax.get_xlabel() == "time (s)"]
    assert len(series) == 4                  # x and y of each trial
    r = fig.canvas.get_renderer()
    legends = [ax.get_legend() for ax in series if ax.get_legend() is not None]
    assert len(legends) == 2 and all(len(leg.get_texts()) == 6 for leg in legends)    # one entry a marker
    for leg in legends:
        for ax in _data_axes(fig):
            assert not leg.get_window_extent(r).overlaps(ax.get_window_extent(r))
    sup = figs["series_verdict/markers.png"]._suptitle.get_text()
    assert "6 of 20 states shown" in sup      # a map per state would be a 20-panel strip


def _title_lines(fig):
    sup = fig._suptitle.get_text() if fig._suptitle is not None else ""
    return sup.split("\n")


def test_titles_are_a_few_words_with_the_scene_and_model_below(out):
    _, figs, _ = out
    for name, fig in figs.items():
        lines = _title_lines(fig)
        assert len(lines[0]) <= TITLE_CHARS, f"{name}: a title of {len(lines[0])} characters: {lines[0]!r}"
        assert "_" not in lines[0], f"{name}: code names in the title {lines[0]!r} (words; names below)"
    for name, scene in ((S, "ultrasonic"), ("series.png", "my_experiment"), ("forces.png", "indent_hold_force"),
                        ("predict.png", "my_experiment")):
        sub = " ".join(_title_lines(figs[name])[1:])
        assert f"scene {scene}" in sub and "three_element model" in sub, (name, sub)
    assert "scene ultrasonic" in " ".join(_title_lines(figs[SV])[1:])
    assert _title_lines(figs["predict.png"])[0] == "Predicted marker displacements"


def _label_boxes(fig, r):
    """(what, box) of every axis label and axes title of ``fig``."""
    out = []
    for ax in fig.axes:
        for what, t in (("x label", ax.xaxis.label), ("y label", ax.yaxis.label), ("title", ax.title)):
            if t.get_visible() and t.get_text().strip():
                out.append((f"{what} {t.get_text()!r}", t.get_window_extent(r)))
    return out


def test_no_legend_covers_an_axis_label_or_title(out):
    _, figs, _ = out
    for name, fig in figs.items():
        r = fig.canvas.get_renderer()
        legends = list(fig.legends) + [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None]
        for leg in legends:
            box = leg.get_window_extent(r).shrunk(0.98, 0.98)
            for what, lab in _label_boxes(fig, r):
                assert not box.overlaps(lab), f"{name}: a legend covers the {what}"
        boxes = _label_boxes(fig, r)          # nor one label another (an x label over the next row's title)
        for (wa, a), (wb, b) in combinations(boxes, 2):
            i = a.intersection(a, b)
            assert i is None or i.width * i.height < 4.0, f"{name}: the {wa} and the {wb} overlap"
        sup = fig._suptitle
        if sup is not None:
            for what, lab in boxes:
                assert not sup.get_window_extent(r).overlaps(lab), f"{name}: the title covers the {what}"


def test_time_series_start_at_t0_along_the_simulated_path(out):
    _, figs, _ = out
    for name in TIME_SERIES + ("forces_verdict/forces.png",):
        axes = [ax for ax in _data_axes(figs[name]) if ax.get_xlabel() == "time (s)"]
        assert axes, name
        for ax in axes:
            assert ax.get_xlim()[0] <= 0.0, f"{name}: {ax.get_title()!r} starts at {ax.get_xlim()[0]} s"
            paths = [ln for ln in ax.lines if ln.get_linestyle() not in ("None", "", " ") and len(ln.get_xdata()) > 1]
            if "residual" in ax.get_title():
                continue
            assert paths, f"{name}: {ax.get_title()!r} has no simulated line"
            for ln in paths:
                t = np.asarray(ln.get_xdata(), dtype=float)
                assert t[0] == 0.0, f"{name}: a line of {ax.get_title()!r} starts at {t[0]} s, not t = 0"
                assert t.size > 200, f"{name}: {t.size} instants, the frames only (not the simulated path)"
    # the push 0-1 s (frames from 1 s): drawn, the path rising through it
    ax = next(a for a in figs["forces.png"].axes if a.get_title() == "trial 1: marker y")
    ln = next(ln for ln in ax.lines if len(ln.get_xdata()) > 200)
    t, y = np.asarray(ln.get_xdata()), np.asarray(ln.get_ydata())
    inside = (t > 0) & (t < 1)
    assert inside.sum() >= 10 and y[inside].min() < 0, "the push before the first frame is not drawn"


def _maps(fig):
    return [ax for ax in fig.axes if ax.get_xlabel().startswith("x (mm")]


def test_measured_and_fitted_displacements_stay_visible_where_they_coincide(out):
    from matplotlib.quiver import Quiver

    _, figs, _ = out
    palette = {c.lower() for c in OKABE_ITO.values()}
    for name in (S, "series.png", "forces.png"):
        for ax in _maps(figs[name]):
            # (labelled in the one key of the figure, "_"-prefixed in the other maps)
            fits = [ln for ln in ax.lines if ln.get_label().lstrip("_") in ("joint fit of all trials",
                                                                           "the trial's own fit")]
            assert fits, f"{name}: no fit drawn"
            for ln in fits:            # open symbols: what lies under them shows through
                assert ln.get_markerfacecolor() == "none" and ln.get_linestyle() in ("None", "", " ")
                assert str(ln.get_markeredgecolor()).lower() in palette
            if len(fits) == 2:         # different shapes and sizes: a circle inside a square
                a, b = fits
                assert a.get_marker() != b.get_marker() and abs(a.get_markersize() - b.get_markersize()) >= 3
                assert a.get_markeredgecolor() != b.get_markeredgecolor()
            arrows = [c for c in ax.collections if isinstance(c, Quiver)]
            assert len(arrows) == 1 and arrows[0].get_zorder() > max(ln.get_zorder() for ln in ax.lines
                                                                     if ln.get_linestyle() == "--")
    for name in TIME_SERIES:           # coinciding curves: told apart by style, not colour alone
        for ax in (a for a in figs[name].axes if a.get_title().startswith("trial") and "marker" in a.get_title()):
            styles = [(ln.get_color(), str(ln.get_linestyle()), ln.get_marker()) for ln in ax.lines
                      if len(ln.get_xdata()) > 200]
            assert len(set(styles)) == len(styles) and len({s[1] for s in styles}) >= min(len(styles), 4), name


def test_each_marker_carries_its_error(out):
    import re

    _, figs, _ = out
    for ax in _maps(figs[S]):
        notes = [t.get_text() for t in ax.texts if re.fullmatch(r"#\d+\n(\d+\.\d\d|-)", t.get_text())]
        assert len(notes) == 5, notes          # five markers a trial
    leg = figs[S].legends[0]
    assert any("measured to its fitted end" in t.get_text() for t in leg.get_texts())


def test_a_prediction_draws_its_path_and_claims_no_measurement(out):
    _, figs, _ = out
    fig = figs["predict.png"]
    (m,) = _maps(fig)
    labels = m.get_legend_handles_labels()[1] + [t.get_text() for t in m.get_legend().get_texts()]
    assert not any("measured" == lab for lab in labels), labels     # nothing measured at the last frame
    assert any("simulated" in lab for lab in labels)
    for ax in (a for a in fig.axes if a.get_xlabel() == "time (s)"):
        lo, hi = ax.get_xlim()
        assert lo <= 0 and hi >= 9.0, (lo, hi)                       # the 10 s of the frames, not +/- 0.04 s


def test_verdict_flags_the_markers_not_reproduced(out):
    from matplotlib.colors import to_hex
    from matplotlib.patches import Circle

    from sweep.plots import FLAG

    _, figs, rep = out
    fig = figs[SV]
    (ax,) = [a for a in fig.axes if a.get_xlabel().startswith("x (mm")]
    n_bad = int(np.sum(rep["cls"][-1] == "not reproduced"))
    assert n_bad > 0
    flagged = [t for t in ax.texts if to_hex(t.get_color()) == FLAG.lower()]
    assert len(flagged) == n_bad and all(t.get_fontweight() == "bold" for t in flagged)
    rings = [p for p in ax.patches if isinstance(p, Circle)]
    assert sum(to_hex(p.get_edgecolor()) == FLAG.lower() for p in rings) == n_bad
    assert all(p.get_linewidth() >= 1.2 for p in rings)         # resolution circles seen, not hairlines
    r = fig.canvas.get_renderer()
    box = ax.get_window_extent(r)
    assert box.height >= 0.4 * box.width, "a flat strip of a map"


def test_outputs_with_no_variance_are_marked_not_coloured():
    rng = np.random.default_rng(0)
    Y = np.column_stack([rng.normal(size=64), 1e-13 * rng.normal(size=64), np.full(64, 2.0)])
    assert no_variance(Y).tolist() == [False, True, True]
    names, outputs = ["E", "nu"], ["marker 1 x (mm)", "marker 3 x (mm)", "fit error (mm)"]
    sob = {k: np.array([[0.6, 0.3], [0.64, 1.17], [0.1, 0.2]]) for k in ("S1", "ST")}
    sob.update(no_variance=np.array([False, True, False]), n_runs=64)
    mor = dict(mu_star=np.array([[0.5, 0.1], [1e-13, 2e-13], [0.2, 0.1]]), no_variance=sob["no_variance"], n_runs=30)
    for fig in (sobol_figure(sob, names, outputs), morris_figure(mor, names, outputs)):
        fig.canvas.draw()
        for ax in (a for a in fig.axes if a.images):
            shown = np.ma.getmaskarray(ax.images[0].get_array())
            assert shown[1].all() and not shown[[0, 2]].any(), "the flat row is not coloured"
            cells = [t.get_text() for t in ax.texts]
            assert "0.64" not in cells and "1e-13" not in cells
            assert any("no variance" in t for t in cells)


def test_profiles_say_a_flat_parameter_is_not_identified_and_show_the_best_point():
    va, vb = np.array([1e4, 3e4, 1e5]), np.array([1e5, 3e5, 1e6])
    d = np.array([[40.0, 40.0, 41.0], [0.0, 0.5, 1.0], [30.0, 30.5, 31.0]])      # C_vis flat, E pinned
    fig = profiles_figure({("E", "C_vis"): (va, vb, d)}, shipped("ultrasonic"))
    fig.canvas.draw()
    (ax,) = [a for a in fig.axes if a.get_xlabel() == "E (Pa)"]
    notes = [t.get_text() for t in ax.texts]
    assert any("C_vis" in t and "not identified" in t for t in notes) and not any("E and" in t for t in notes)
    best = [ln for ln in ax.lines if ln.get_label() == "best grid point"]
    assert len(best) == 1 and best[0].get_markersize() >= 12 and best[0].get_markeredgecolor() == "w"


def test_demo_meshes_have_axis_labels(out):
    _, figs, _ = out
    fig = figs["demo/deformed_meshes.png"]
    axes = _data_axes(fig)
    assert len(axes) == 15
    assert {_label_of(ax, "x") for ax in axes} == {"x (m)"}
    assert all(_label_of(ax, "y").endswith("y (m)") for ax in axes)


# ------------------------------------------------------------------ the analysis commands' figures
# Drawn by each command's own plotting function on small synthetic inputs (no sweep): the gallery's
# `--all` draws them on the commands' quick runs.

def _check_reads_well(name, fig):
    """What every figure must pass: a short title in words, text >= 9 pt, every data axes labelled,
    no legend over an axis label, a title or another label, nor over the points of its axes."""
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    lines = _title_lines(fig)
    assert lines[0] and len(lines[0]) <= TITLE_CHARS and "_" not in lines[0], (name, lines[0])
    assert len(lines) >= 2, f"{name}: no subtitle (scene, model)"
    small = [(t.get_text(), t.get_fontsize()) for t in _texts(fig) if t.get_fontsize() < MIN_FONT_PT]
    assert not small, f"{name}: text under {MIN_FONT_PT} pt: {small[:5]}"
    for ax in _data_axes(fig):
        assert _label_of(ax, "x") and _label_of(ax, "y"), f"{name}: {ax.get_title()!r} lacks an axis label"
    legends = list(fig.legends) + [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None]
    boxes = _label_boxes(fig, r) + [("title", fig._suptitle.get_window_extent(r))]
    for leg in legends:
        box = leg.get_window_extent(r).shrunk(0.98, 0.98)
        for what, lab in boxes:
            assert not box.overlaps(lab), f"{name}: a legend covers the {what}"
        for ax in _data_axes(fig):
            if box.overlaps(ax.get_window_extent(r)):
                pts = _points_px(ax, r)
                inside = (pts[:, 0] > box.x0) & (pts[:, 0] < box.x1) & (pts[:, 1] > box.y0) & (pts[:, 1] < box.y1)
                assert not inside.any(), f"{name}: a legend covers {int(inside.sum())} points of {ax.get_title()!r}"


def _study_inputs():
    conv = {p: dict(seconds_per_point=[1e-4, 4e-4, 2e-3], max_error_mm=[0.4, 0.1, 0.025]) for p in ("union_jack", "right")}
    tconv = dict(rk4=[dict(seconds_per_point=1e-4 * 2 ** k, error_mm=0.5 / 16 ** k, dt=0.01 / 2 ** k) for k in range(4)])
    peer = dict(rows=[dict(method=m, seconds_per_point=s, error_mm=e) for m in ("BDF", "Radau")
                      for s, e in ((0.5, 1e-3), (2.0, 1e-6))])
    dyn = [dict(mesh=(12, 5), ran=False, estimated_seconds=1e4)]
    engine = dict(rows=[dict(name=n, level=lv, fraction=0.25, seconds_per_point=s, error_mm=e)
                        for n, lv, s, e in (("first", (24, 10), 5e-4, 0.05), ("now", (96, 40), 1e-2, 0.004))])
    stab = [dict(form=f, predicted_dt=p, measured_dt=1.05 * p) for f, ps in (("dynamic", (1e-4, 1e-3)),
                                                                           ("quasi_static", (1e-2, 1e-1))) for p in ps]
    lock = [dict(nu=nu, union_jack_error_mm=0.03, right_error_mm=0.08 / (0.5 - nu) * 0.2) for nu in (0.3, 0.45, 0.49, 0.499)]
    return conv, tconv, peer, dyn, engine, stab, lock


def test_analysis_figures_read_well_on_synthetic_inputs(tmp_path, monkeypatch):
    from sweep.analyses import hypotheses, identifiability, models, reduction, study, timeseries
    from sweep.plots import record_figures

    rng = np.random.default_rng(0)
    conv, tconv, peer, dyn, engine, stab, lock = _study_inputs()
    design = identifiability.DESIGNS
    ident = [dict(design=d, recovered=identifiability.scaled(identifiability.TRUTH) + 0.05 * rng.normal(size=(4, 6)),
                  identified=np.array([n > 0] * 6), se=np.full(6, 0.1), s=np.logspace(2, -1 - 10 * (n == 0), 6))
             for n, d in enumerate(design)]
    tables = {t: [dict(label=m, AIC=a, rms=0.3 + 0.1 * a) for m, a in (("elastic", 9.0), ("maxwell", 2.0),
                                                                    ("three_element", 0.0))]
              for t in ("trial_1", "trial_2", "joint")}
    cv = {m: {"1->2": 0.9 - 0.05 * i, "2->1": 1.0 - 0.05 * i} for i, (m, _) in enumerate(models.MODELS)}
    off = np.array([-6.0, -3.125, 0.0, 3.125, 6.0])
    monkeypatch.setattr(hypotheses, "offset_profile", lambda path, trial: (off, 1.0 + 0.02 * (off - trial) ** 2))
    prof = {t: dict(offsets=off, sse=40 + (off - t) ** 2, sse_min=40.0, sigma_fit=0.9) for t in (1, 2)}
    files = {(load, "fitted offset"): None for load, _, _ in hypotheses.LOADS}
    combos = ["floor=sliding, plane=strain", "floor=fixed, plane=strain"]
    htables = {t: [dict(label=c, AIC=10.0 * i) for i, c in enumerate(combos)] for t in ("trial_1", "joint")}
    info = dict(main="joint", sigma=0.204, scene="my_experiment", data_file="markers.csv", model="three_element",
                best=combos[0])
    sa = {"3D": [dict(level=[6, 2, 6], seconds_per_point=2e-3, error_mm=1.2), dict(level=[12, 4, 12],
                                                                                 seconds_per_point=1e-2, error_mm=0.5)],
          "2D plane strain, contact pressure": [dict(level=[12, 5], seconds_per_point=2.5e-4, error_mm=0.5),
                                                dict(level=[24, 10], seconds_per_point=4e-4, error_mm=0.13)]}
    diffs = {"plane strain, contact pressure": dict(max_diff_mm=3.6), "plane stress, depth average": dict(max_diff_mm=4.5)}
    t = np.linspace(0.04, 12.0, 60)
    shape = np.where(t < 6, -t / 6, -(1 - (t - 6) / 12))[:, None, None] * np.array([[0.1, 3.0]] * 5)[None]
    video = dict(t_s=t, initial_mm=np.zeros((5, 2)), readings_mm=np.round(2 * shape) / 2)
    x = timeseries.scaled(timeseries.TRUTH)
    ts = {n: dict(video=video if n != "snapshot" else dict(video, t_s=t[:1] * 0 + 6.0, readings_mm=shape[29:30]),
                  fit_mm=shape.reshape(t.size, -1), x=x,
                  rounding=dict(factor95=np.full(6, np.inf if n == "snapshot" else 1.4)),
                  iid=dict(factor95=np.full(6, 1.1)), height_known=dict(rounding=dict(E=1.2, C_ela=1.3, C_vis=1.5)))
          for n in ("snapshot", "creep", "creep_recovery")}
    with record_figures() as figs:
        study.plot_speed_accuracy(conv, tconv, peer, dyn, tmp_path / "speed_accuracy.png", engine)
        study.plot_stability(stab, tmp_path / "stability.png")
        study.plot_locking(lock, tmp_path / "locking.png")
        identifiability._plot_recovery(ident, tmp_path / "recovery.png")
        identifiability._plot_singular(ident, tmp_path / "singular_values.png")
        models._plot(tables, cv, tmp_path / "model_choice.png")
        models._plot(tables, None, tmp_path / "model_choice_spec.png", subtitle="scene my_experiment, data markers.csv",
                     cv_note="needs exactly two trials (the spec compares 1)")
        hypotheses._plot_offsets(files, prof, 0.94, "pressure, fixed floor", tmp_path / "error_vs_offset.png")
        hypotheses._plot_spec(htables, dict.fromkeys(combos), {1: prof[1]}, info, tmp_path / "hypotheses.png")
        reduction._chart(sa, diffs, tmp_path / "reduction.png")
        timeseries._figure(ts, tmp_path / "timeseries.png")
    assert len(figs) == 11
    for name, fig in figs.items():
        _check_reads_well(Path(name).name, fig)
    # what the data do not identify is flagged in words, in the flag colour
    from matplotlib.colors import to_hex

    from sweep.plots import FLAG
    for name in ("recovery.png", "timeseries.png"):
        fig = figs[str(tmp_path / name)]
        notes = [t for ax in fig.axes for t in ax.texts if "not identified" in t.get_text()]
        assert notes and all(to_hex(t.get_color()) == FLAG.lower() for t in notes), name
