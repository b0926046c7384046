"""One palette for every view, and run figures that read at a glance (linear mm, one panel per robot, δ/ε
lines, the worst margin marked, legends off the data); numbers printed rounded with units."""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib
import matplotlib.colors
import matplotlib.pyplot as plt
import mujoco
import numpy as np
import pytest
from dm_control import mjcf

from hiercon_mj import palette
from hiercon_mj.planning.workspace import grid_workspace
from hiercon_mj.sim.arena import build_arena, label_colours
from hiercon_mj.viz.figures import draw_workspace, tracking_error_fig
from hiercon_mj.viz.scene import ROBOT_COLOURS, cell_colours

ROOT = Path(__file__).resolve().parents[1]


def test_the_thesis_labels_keep_their_colours_whatever_else_is_there() -> None:
    base = palette.label_colours({"b", "g", "d"})
    more = palette.label_colours({"a", "b", "c", "d", "g", "z"})
    for lab in ("b", "g", "d"):
        assert base[lab] == more[lab] == palette.LABEL_COLOURS[lab]
    assert len({more[k] for k in more}) == len(more)  # every label (and None) told apart
    # goal green, danger red, base blue: the dominant channel of each (an oracle independent of the table)
    for lab, channel in (("g", 1), ("d", 0), ("b", 2)):
        rgb = palette.rgb8(base[lab])
        assert int(np.argmax(rgb)) == channel, (lab, rgb)
    assert palette.label_text("g") == "g (goal)" and palette.label_text("q") == "q"


def test_robot_colours_stand_out_from_every_label_colour() -> None:
    labels = [palette.rgb8(c) for c in (*palette.LABEL_COLOURS.values(), palette.UNLABELLED_COLOUR)]
    for i in range(len(palette.ROBOT_COLOURS)):
        r = np.array(palette.rgb8(palette.robot_colour(i)), float)
        assert min(np.linalg.norm(r - np.array(lab, float)) for lab in labels) > 60
    assert palette.robot_colour(len(palette.ROBOT_COLOURS)) == palette.robot_colour(0)
    assert ROBOT_COLOURS[1] == palette.hex_int(palette.robot_colour(1))
    with pytest.raises(ValueError, match="robot index"):
        palette.robot_colour(-1)
    with pytest.raises(ValueError, match="'#rrggbb'"):
        palette.rgba("red")
    with pytest.raises(ValueError, match="alpha"):
        palette.rgba("#000000", 2.0)


def test_arena_scene_and_figures_share_the_palette() -> None:
    # sorted order b, d, g used to make the danger cell green in 3-D: now each view reads one table
    ws = grid_workspace(2, 3, labels={"c11": "b", "c13": "g", "c22": "d"})
    model = mjcf.Physics.from_mjcf_model(build_arena(ws, ["r"])).model.ptr
    geom = {c.name: model.geom_rgba[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"cell_{c.name}")]
            for c in ws.cells}
    scene = cell_colours(model, ws)
    for c in ws.cells:
        want = palette.rgba(palette.label_colour(c.label, ws.labels))
        np.testing.assert_allclose(geom[c.name], want, atol=1e-6)
        np.testing.assert_allclose(scene[c.name], want, atol=1e-6)
        np.testing.assert_allclose(label_colours(ws)[c.label], want, atol=1e-6)
    assert geom["c13"][1] > geom["c13"][0] and geom["c22"][0] > geom["c22"][1]  # goal green, danger red
    fig, ax = plt.subplots()
    handles = draw_workspace(ax, ws, planned={"c11", "c12"})
    names = [h.get_label() for h in handles]
    assert names == ["cell label b (base)", "cell label d (danger)", "cell label g (goal)", "planned cells"]
    assert handles[-1].get_linestyle() == "--"
    assert matplotlib.colors.to_hex(handles[2].get_facecolor()) == palette.LABEL_COLOURS["g"]
    assert "planned cells" not in [h.get_label() for h in draw_workspace(ax, ws)]
    plt.close(fig)


def _errors(margin_mm: float, *, eps_mm: float = 10.0) -> dict:
    t = np.linspace(0.0, 10.0, 1001)
    dev = 0.002 + 0.001 * np.sin(t)
    dev[400] = (10.0 - margin_mm) * 1e-3  # the worst deviation, at t = 4 s
    return {"t": t, "deviation": dev, "trk_t": t, "ref_error": dev * 0.9, "sample_t": t[::100],
            "sample_dev": dev[::100] * 0.5, "delta": 0.01, "epsilon": eps_mm * 1e-3, "margin": margin_mm * 1e-3,
            "t_worst": 4.0, "worst": dev[400]}


def test_tracking_error_figure_one_linear_panel_per_robot() -> None:
    errors = {"elisa1": _errors(+2.5), "elisa2": _errors(-3.25, eps_mm=8.0), "elisa3": _errors(0.5)}
    fig = tracking_error_fig(errors)
    axes = fig.axes
    assert len(axes) == 3
    for ax, name in zip(axes, errors, strict=True):
        assert ax.get_yscale() == "linear" and ax.get_ylim()[0] == 0.0
        assert name in ax.get_ylabel() and "[mm]" in ax.get_ylabel()
        levels = sorted(round(line.get_ydata()[0], 6) for line in ax.get_lines()
                        if line.get_linestyle() in ("--", "-."))
        assert 10.0 in levels  # δ in mm
        assert ax.get_ylim()[1] >= max(levels)
    assert sorted(round(line.get_ydata()[0], 6) for line in axes[1].get_lines()
                  if line.get_linestyle() == "-.") == [8.0]  # ε drawn where it differs from δ
    texts = [t.get_text() for ax in axes for t in ax.texts]
    assert any("+2.50 mm at t = 4.0 s" in t for t in texts) and any("-3.25 mm" in t for t in texts)
    # the worst point is marked on the data, at 10 mm − margin
    marks = [line for line in axes[1].get_lines() if line.get_marker() == "v"]
    assert len(marks) == 1 and marks[0].get_ydata()[0] == pytest.approx(13.25)
    # one legend per panel, beside it (not over the data), whose swatches are the panel's own lines:
    # each handle has the colour and style of a line drawn in that panel (issue 28: grey swatches, coloured data)
    fig.canvas.draw()
    for i, ax in enumerate(axes):
        leg = ax.get_legend()
        assert leg is not None and leg.get_window_extent().x0 >= ax.get_window_extent().x1
        drawn = {(matplotlib.colors.to_hex(line.get_color()), line.get_linestyle(), line.get_marker())
                 for line in ax.get_lines()}
        for h in leg.legend_handles:
            key = (matplotlib.colors.to_hex(h.get_color()), h.get_linestyle(), h.get_marker())
            assert key in drawn, (i, key)
        data = [line for line in ax.get_lines() if line.get_label().startswith("|p")]
        assert data and {matplotlib.colors.to_hex(line.get_color()) for line in data} == {palette.robot_colour(i)}
        # the worst-margin mark: neutral, never the goal green / danger red of the cells
        mark = next(line for line in ax.get_lines() if line.get_marker() == "v")
        assert matplotlib.colors.to_hex(mark.get_color()) not in palette.LABEL_COLOURS.values()
    assert "(VIOLATED)" in " ".join(t.get_text() for t in axes[1].texts)
    plt.close(fig)
    with pytest.raises(ValueError, match="no robots"):
        tracking_error_fig({})


def test_sample_deviations_closed_form() -> None:
    from hiercon_mj.runtime.summary import _sample_deviations

    t = np.round(np.arange(0.0, 1.0 + 1e-9, 0.01), 10)
    xy = np.column_stack([t, np.zeros_like(t)])
    mt = np.array([0.0, 0.5, 1.0, 1.5])  # the last has no plant sample within the tolerance
    mxy = np.column_stack([mt + 0.002, np.full(4, -0.003)])
    st, sd = _sample_deviations(t, xy, mt, mxy, 0.0025)
    np.testing.assert_allclose(st, [0.0, 0.5, 1.0])
    np.testing.assert_allclose(sd, [0.003, 0.003, 0.003], atol=1e-12)


def test_run_figures_and_margins_of_a_team_run(tmp_path: Path) -> None:
    """team3 on the ideal driver for 8 s: the per-robot margins of the figure's data give the summary's P1
    margin (their minimum), each attained at the marked point."""
    from hiercon_mj.experiments.config import load_experiment
    from hiercon_mj.runtime.runner import run_experiment, with_run_options
    from hiercon_mj.runtime.summary import tracking_errors

    exp = with_run_options(load_experiment(ROOT / "experiments" / "team3.toml"), driver="ideal", duration=8.0)
    from hiercon_mj.viz.figures import write_figures

    res = run_experiment(exp, out_dir=tmp_path / "run", status=lambda _line: None, figures=write_figures)
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    errs = tracking_errors(res.outcome, res.components)
    assert list(errs) == ["elisa1", "elisa2", "elisa3"]
    margins = [e["margin"] for e in errs.values()]
    assert min(margins) == pytest.approx(summary["contracts"]["P1"]["margin"], abs=1e-12)
    for e in errs.values():
        bound = e["delta"] if e["worst"] == pytest.approx(np.nanmax(e["deviation"])) else e["epsilon"]
        assert bound - e["worst"] == pytest.approx(e["margin"], abs=1e-12)
    for name in ("trajectory", "tracking_error", "solve_times"):
        assert (tmp_path / "run" / "figures" / f"{name}.png").stat().st_size > 10_000
    from hiercon_mj.viz.figures import trajectory_fig

    fig = trajectory_fig(res.outcome, res.components, planned={"c11"})
    ax = fig.axes[0]
    paths = [line for line in ax.get_lines() if "plant" in line.get_label()]
    colours = [matplotlib.colors.to_hex(line.get_color()) for line in paths]
    assert colours == [palette.robot_colour(i) for i in range(3)] and len(set(colours)) == 3
    labels = [h.get_label() for h in ax.get_legend().legend_handles]
    assert "start (in the robot's colour)" in labels  # the square start marker is explained
    names = {t.get_text().split(" ")[0]: t for t in ax.texts}
    c11 = next(c for c in res.components.workspace.cells if c.name == "c11")
    vx, vy = np.asarray(c11.vertices)[:, 0], np.asarray(c11.vertices)[:, 1]
    x, y = names["c11"].get_position()
    # the name sits in the cell's upper-left quarter, drawn above the paths
    assert vx.min() < x < vx.mean() and vy.mean() < y < vy.max()
    assert names["c11"].get_zorder() > max(line.get_zorder() for line in paths)
    fw, fh = fig.get_size_inches()
    x0, y0, x1, y1 = res.components.workspace.bounds
    assert fh / fw == pytest.approx((y1 - y0) / (x1 - x0), rel=0.01)  # the figure takes the workspace's shape
    plt.close(fig)


def test_compare_prints_rounded_numbers_with_units() -> None:
    from hiercon_mj.commands.compare import format_comparison
    from hiercon_mj.experiments.compare import Comparison, _fmt

    rec = {"verdict": "completed", "spec_satisfied": True, "completion_s": 4.6000000000000005,
           "P1.margin": 0.0007199999999999999, "P2.margin": -0.0123456789, "P3.margin": None}
    comp = Comparison("x", ["elisa1"], {}, {"nominal": {"elisa1": {"rms_m": 0.0123456, "final_m": 0.00200000001,
                                                                   "segment_rms_m": 0.00033333}}},
                      rec, {"nominal": dict(rec)}, {}, ["a note"], {})
    text = "\n".join(format_comparison(comp))
    assert "completion 4.60 s" in text and "P1 +0.72 mm" in text and "P2 -12.35 mm" in text and "P3 –" in text
    assert "RMS 12.35 mm" in text and "final 2.00 mm" in text and "re-anchored RMS 0.33 mm" in text
    assert "4.6000000000000005" not in text and "0.00071999" not in text
    assert _fmt(0.0007199999999999999, "P1.margin") == "+0.72 mm"
    assert _fmt(4.6000000000000005, "completion_s") == "4.60 s"
    assert _fmt(0.0123456, "tracking_rms_m") == "12.35 mm" and _fmt(True) == "yes"


def _cie_lab(colour: str) -> np.ndarray:
    """CIE 1976 L*a*b* of an sRGB ``#rrggbb`` colour, D65 white (IEC 61966-2-1 sRGB transfer curve and
    matrix; CIE 15:2004 L*a*b* formulas) — computed here, independent of matplotlib and the palette."""
    c = np.array([int(colour[i:i + 2], 16) / 255.0 for i in (1, 3, 5)])
    lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    m = np.array([[0.4124, 0.3576, 0.1805], [0.2126, 0.7152, 0.0722], [0.0193, 0.1192, 0.9505]])
    xyz = m @ lin / np.array([0.95047, 1.0, 1.08883])
    f = np.where(xyz > (6 / 29) ** 3, np.cbrt(xyz), xyz / (3 * (6 / 29) ** 2) + 4 / 29)
    return np.array([116 * f[1] - 16, 500 * (f[0] - f[1]), 200 * (f[1] - f[2])])


def test_a_teams_robot_colours_do_not_look_alike() -> None:
    """Issue 28: two of team3's three robots looked alike (purple and magenta, ΔE*ab 47, both saturated
    and mid-dark). The first three robot colours now differ by ΔE*ab > 60 pairwise and in lightness L* by
    more than 10 (one of the three is near-black)."""
    labs = [_cie_lab(palette.robot_colour(i)) for i in range(3)]
    for i in range(3):
        for j in range(i + 1, 3):
            assert np.linalg.norm(labs[i] - labs[j]) > 60, (i, j)
    lightness = sorted(lab[0] for lab in labs)
    assert min(np.diff(lightness)) > 10
    assert np.linalg.norm(_cie_lab("#7b3294") - _cie_lab("#e7298a")) < 50  # the old look-alike pair


def test_solve_times_count_axis_has_integer_ticks() -> None:
    from hiercon_mj.viz.figures import solve_times_fig

    # 18 solves in the first bin: matplotlib's default locator puts ticks at 0, 2.5, 5, 7.5, ... here
    fig = solve_times_fig(np.r_[np.full(18, 0.4), [4.2, 8.1, 0.9, 1.5, 2.0]], solver="daqp")
    ax = fig.axes[0]
    fig.canvas.draw()
    ticks = ax.get_yticks()
    assert len(ticks) >= 2 and np.all(ticks == np.round(ticks)), ticks  # no 2.5 / 7.5 for counts
    plt.close(fig)


def test_each_robots_top_plate_has_its_legend_colour() -> None:
    """Issue 28: the video drew the robot with the model's blue top plate (the base cells' colour) while its
    legend swatch was the robot's orange. The arena (video, meshcat scene, MuJoCo viewer) now paints each
    robot's top plate in palette.robot_colour(index), the colour of its legend swatch."""
    from hiercon_mj.sim.arena import TOP_PLATE_GEOM

    ws = grid_workspace(2, 3, labels={"c11": "b"})
    names = ["elisa1", "elisa2", "elisa3"]
    model = mjcf.Physics.from_mjcf_model(build_arena(ws, names)).model.ptr
    for i, name in enumerate(names):
        gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"{name}/{TOP_PLATE_GEOM}")
        assert gid >= 0
        np.testing.assert_allclose(model.geom_rgba[gid], palette.rgba(palette.robot_colour(i)), atol=1e-6)
        assert not np.allclose(model.geom_rgba[gid][:3], palette.rgba(palette.LABEL_COLOURS["b"])[:3], atol=0.1)
