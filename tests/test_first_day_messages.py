"""Issue 28 item 4: the output a first day reads (plan summary, sweep report wording, --max-runs)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from hiercon_mj.cli import main
from hiercon_mj.commands.plan import summarise_removed
from hiercon_mj.commands.sweep import sweep_tally
from hiercon_mj.experiments.sweep.units import fmt_spread

ROOT = Path(__file__).resolve().parents[1]
TEAM3 = ROOT / "experiments" / "team3.toml"


def test_plan_summarises_the_removed_moves_and_lists_them_with_verbose(capsys: pytest.CaptureFixture[str]) -> None:
    # experiments/team3.toml: a 4 x 5 grid (rows = 4, cols = 5). Every 2 x 2 block of cells has two diagonals,
    # each removed in both directions (planning/workspace: a diagonal pair's union is not convex), so
    # (4 - 1) * (5 - 1) * 2 * 2 = 48 moves are removed.
    expected = (4 - 1) * (5 - 1) * 2 * 2
    assert main(["plan", str(TEAM3)]) == 0
    out = capsys.readouterr().out
    assert f"reachability check: {expected} (--verbose lists them)" in out
    moves = re.findall(r"^  c\d\d -> c\d\d: ", out, flags=re.M)
    assert moves == [], "the default output lists no single move"
    assert f"  {expected} × union of <from> and <to> is not convex (diagonal neighbours)" in out
    assert main(["plan", str(TEAM3), "--verbose"]) == 0
    verbose = capsys.readouterr().out
    listed = re.findall(r"^  c\d\d -> c\d\d: union of c\d\d and c\d\d is not convex", verbose, flags=re.M)
    assert len(listed) == expected


def test_summarise_removed_groups_by_reason() -> None:
    removed = [("c1", "c2", "c1 to c2 not reachable in 15 steps"), ("c2", "c3", "c2 to c3 not reachable in 15 steps"),
               ("c4", "c5", "union of c4 and c5 is not convex")]
    assert summarise_removed(removed, examples=1) == [
        "2 × <from> to <to> not reachable in 15 steps: c1 -> c2, ... (1 more)",
        "1 × union of <from> and <to> is not convex: c4 -> c5"]


def test_spread_of_equal_values_is_zero_in_the_means_unit() -> None:
    # the "50 ms ± 4.01e-15 ms": three rise times of 0.05 s whose float std is not exactly 0
    vals = np.array([0.05, 0.05, 0.05]) + np.array([0.0, 1e-17, -1e-17])
    assert fmt_spread(vals.mean(), vals.std(), "s") == "50 ms ± 0 ms"
    assert fmt_spread(0.0427, 0.000471, "s") == "42.7 ms ± 0.471 ms"
    assert fmt_spread(0.028, 0.0021, "m") == "28 mm ± 2.1 mm"
    assert fmt_spread(0.5, 0.1, "1") == "50 % ± 10 %"
    assert fmt_spread(0.9, None, "-") == "0.9"


def test_sweep_tally_counts_in_plurals() -> None:
    assert sweep_tally(45, 0, 0) == "45 points run, 0 resumed, 0 failed"
    assert sweep_tally(1, 2, 0, left=1) == "1 point run, 2 resumed, 0 failed, 1 point left (--max-runs)"


def test_max_runs_caps_a_sweep_and_the_report_says_what_it_pools(tmp_path: Path,
                                                                  capsys: pytest.CaptureFixture[str]) -> None:
    """``sweep --max-runs``: a capped call runs that many points and the next one the rest; the report
    names what each plot row pools (one seed: no "std over seeds")."""
    sweep = tmp_path / "w.toml"
    sweep.write_text('name = "w"\nkind = "wheel_step"\nobjective = "step.left_rise_s"\n'
                     'step = { left = 0.1, right = 0.1, duration = 0.3 }\n'
                     '[plot]\nx = "servo.kv"\ny = ["step.left_rise_s"]\n'
                     '[[parameters]]\nkey = "knobs.wheel_gain_left"\nvalues = [0.9, 1.0]\n'
                     '[[parameters]]\nkey = "servo.kv"\nvalues = [4.5e-5, 9e-5]\n', encoding="utf-8")
    out = tmp_path / "out"
    assert main(["sweep", str(sweep), "--out", str(out), "--no-progress", "--max-runs", "3"]) == 0
    err = capsys.readouterr().err
    assert "3 points run, 0 resumed, 0 failed, 1 point left (--max-runs)" in err and "run the 1 left" in err
    report = (out / "report.md").read_text(encoding="utf-8")
    assert "1 point not run yet" in report
    assert main(["sweep", str(sweep), "--out", str(out), "--no-progress"]) == 0
    assert "1 point run, 3 resumed, 0 failed," in capsys.readouterr().err
    report = (out / "report.md").read_text(encoding="utf-8")
    assert "std over seeds" not in report and "one seed: no spread over seeds" in report
    assert "Each row pools the runs over knobs.wheel_gain_left (2 values): mean ± std over them." in report
    assert "| – | – | – | 1 |" in report  # best table: no std of one run (spec, P1–P3: wheel steps have none)
    assert main(["sweep", str(sweep), "--out", str(out), "--max-runs", "0"]) == 2
    assert "`--max-runs` must be at least 1, got 0" in capsys.readouterr().err


def _help(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    with pytest.raises(SystemExit) as exc:
        main([*argv, "--help"])
    assert exc.value.code == 0
    return capsys.readouterr().out


def test_every_commands_help_ends_with_the_exit_codes(capsys: pytest.CaptureFixture[str]) -> None:
    """One shared epilog (commands/exitcodes.py EPILOG) on every command and sub-command."""
    import argparse

    from hiercon_mj.cli import COMMANDS, build_parser
    from hiercon_mj.commands.exitcodes import EPILOG, MEANINGS

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    seen = 0
    for name in COMMANDS:
        out = _help([name], capsys)
        assert out.rstrip().endswith(EPILOG.rstrip()), f"hiercon {name} --help lacks the exit codes"
        assert all(f"  {int(c):>3}  " in out for c in MEANINGS)
        seen += 1
        for action in sub.choices[name]._actions:  # nested commands: hiercon lab run, bench ...
            if isinstance(action, argparse._SubParsersAction):
                for child in action.choices:
                    assert _help([name, child], capsys).rstrip().endswith(EPILOG.rstrip()), f"{name} {child}"
                    seen += 1
    assert seen > len(COMMANDS), "the nested commands were checked too"


def _lines_defn():
    from hiercon_mj.experiments.sweep import sweep_from_mapping

    return sweep_from_mapping({"name": "w", "kind": "wheel_step", "objective": "step.left_rise_s",
                               "step": {"left": 0.1, "right": 0.1, "duration": 0.3},
                               "plot": {"x": "servo.kv", "group": "knobs.command_latency",
                                        "y": ["step.left_rise_s", "step.left_ratio"]},
                               "parameters": [{"key": "knobs.command_latency", "values": [0.0, 0.02, 0.04]},
                                              {"key": "servo.kv", "values": [4.5e-5, 9e-5, 1.8e-4]}]})


def test_sweep_lines_stay_visible_and_the_y_range_is_not_exaggerated() -> None:
    """Issue 28 item 5: three coinciding curves hid each other, "mean over 1 seed" with nothing averaged,
    and a 0.8988-0.9005 y-range made 0.2 % look like an effect."""
    import matplotlib.colors
    import matplotlib.pyplot as plt

    from hiercon_mj import palette
    from hiercon_mj.experiments.sweep.figures import MIN_RELATIVE_SPAN, honest_ylim, line_panels_fig

    defn = _lines_defn()
    ratio = {0.0: [0.8988, 0.8990, 0.9005], 0.02: [0.8992, 0.8991, 0.9001], 0.04: [0.8989, 0.9003, 0.8995]}
    rows = [{"status": "ok", "param.knobs.command_latency": lat, "param.servo.kv": kv,
             "step.left_rise_s": 0.05 - 0.1 * kv * 100, "step.left_ratio": ratio[lat][i]}  # rise: the same curve
            for lat in ratio for i, kv in enumerate((4.5e-5, 9e-5, 1.8e-4))]
    fig = line_panels_fig(rows, defn)
    rise, ratio_ax = fig.axes[0], fig.axes[1]
    lines = [c.lines[0] for c in rise.containers]  # the data line of each errorbar
    styles = {(matplotlib.colors.to_hex(h.get_color()), h.get_marker(), h.get_linestyle()) for h in lines}
    assert len(lines) == 3 and len(styles) == 3, "each group has its own colour, marker and line style"
    assert not {s[0] for s in styles} & set(palette.LABEL_COLOURS.values())
    assert len({line.get_markersize() for line in lines}) == 3  # open markers of shrinking size: all visible
    assert len({tuple(np.round(line.get_xdata(), 12)) for line in lines}) == 3  # a small sideways offset
    lo, hi = ratio_ax.get_ylim()
    assert hi - lo >= MIN_RELATIVE_SPAN * 0.9005 - 1e-12  # not 0.8988-0.9005
    assert fig._suptitle.get_text() == "each point: one run"  # nothing pooled: no "mean over 1 seed"
    plt.close(fig)
    assert honest_ylim(0.8988, 0.9005) == pytest.approx((0.8996500 - 0.045025, 0.8996500 + 0.045025))
    assert honest_ylim(0.0, 1.0) is None and honest_ylim(-1.0, -0.5) is None


def test_calibration_titles_say_what_they_show() -> None:
    """Not "LR 0 vs 9.88": whether the effect was found, and the test that decided (calibrate.py's module
    docstring: LR = (SSE₀ − SSE₁) / (σ̂² τ) against a χ²₁ quantile)."""
    from hiercon_mj.experiments.calibrate import EffectTest, profile_title

    absent = EffectTest("total_delay", best=0.0, selected=0.0, statistic=0.0, threshold=9.88, significant=False)
    found = EffectTest("deadband", best=0.01, selected=0.01, statistic=42.0, threshold=10.4, significant=True)
    assert profile_title("delay", absent) == "delay: not found, 0 written (fit gain 0 ≤ 9.88 needed)"
    assert profile_title("deadband", found) == "deadband: found (fit gain 42 > 10.4 needed)"
    assert profile_title("deadband", None) == "deadband: not tested"


def test_margins_bars_are_labelled_and_never_goal_green_or_danger_red() -> None:
    import matplotlib.colors
    import matplotlib.pyplot as plt

    from hiercon_mj import palette
    from hiercon_mj.experiments.compare import margins_fig

    rec = {"P1.margin": 0.00592, "P2.margin": 0.00593, "P3.margin": 0.01642}
    closed = {"ideal": {"P1.margin": 0.00727, "P2.margin": 0.00593, "P3.margin": 0.01621},
              "nominal": dict(rec), "calibrated": {"P1.margin": 0.00592, "P2.margin": -0.001, "P3.margin": None}}
    fig = margins_fig(rec, closed)
    ax = fig.axes[0]
    colours = [matplotlib.colors.to_hex(c.patches[0].get_facecolor()) for c in ax.containers]
    # matplotlib's default cycle gave C2 green / C3 red to the 3rd and 4th bars
    forbidden = {*palette.LABEL_COLOURS.values(), "#2ca02c", "#d62728"}
    assert len(set(colours)) == 4 and not set(colours) & forbidden
    texts = sorted(t.get_text() for t in ax.texts)
    assert texts.count("+5.93") == 3 and "-1.00" in texts and "–" in texts  # equal bars still read; P3 missing
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["recorded", "ideal", "nominal", "calibrated"]
    plt.close(fig)


@pytest.mark.parametrize("missing", [False, True])
def test_ctrl_c_after_the_run_directory_is_done_says_whether_figures_are_missing(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], missing: bool) -> None:
    """Issue 28 item 4: "some figures are missing" was printed whenever the summary had been written, even
    with every figure there (a Ctrl-C held back while the report was written). It now follows the runner's
    own record of skipped figures (``on_commit(committed, figures_missing)``)."""
    from hiercon_mj.commands import run as run_cmd
    from hiercon_mj.experiment import load_experiment
    from hiercon_mj.runtime import runner
    from hiercon_mj.runtime.rundir import Committed

    out = tmp_path / "run"

    def fake_run(exp: object, *, out_dir: Path, on_commit, **kw: object) -> None:
        on_commit(Committed(Path(out_dir)), missing)
        raise KeyboardInterrupt

    monkeypatch.setattr(run_cmd, "build_or_no_plan", lambda *a, **k: object())
    monkeypatch.setattr(runner, "run_experiment", fake_run)
    exp = load_experiment(ROOT / "experiments" / "thesis_ch7.toml")
    assert run_cmd.execute(exp, out, quiet=True) == 130
    err = capsys.readouterr().err
    if missing:
        assert f"interrupted; the run directory is complete but some figures are missing: {out}" in err
    else:
        assert f"interrupted; the run directory is complete: {out}" in err and "missing" not in err
