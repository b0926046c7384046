"""``hiercon run`` / ``hiercon bench fullstack`` from the command line (exit codes, files, errors)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hiercon_mj.cli import main

ROOT = Path(__file__).resolve().parents[1]
CH7 = str(ROOT / "experiments" / "thesis_ch7.toml")


@pytest.mark.slow
def test_run_duration_writes_the_run_directory(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    code = main(["run", CH7, "--driver", "ideal", "--duration", "6", "--seed", "4", "--out", str(out), "--quiet"])
    assert code == 3  # ran fine, but 6 s is not a lap: the specification is not (yet) satisfied
    s = json.loads((out / "summary.json").read_text())
    assert s["verdict"] == "duration" and s["seed"] == 4 and s["laps_completed"] == 0 and not s["spec_satisfied"]
    assert s["metrics"]["sim_s"] == pytest.approx(6.0)
    for name in ("config.toml", "log.mcap", "report.md", "figures/trajectory.png"):
        assert (out / name).is_file(), name
    assert "verdict: duration" in capsys.readouterr().out
    # the same directory again is refused, not overwritten
    assert main(["run", CH7, "--driver", "ideal", "--duration", "1", "--out", str(out), "--quiet"]) != 0


@pytest.mark.slow
def test_bad_input_is_a_clean_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", str(tmp_path / "nope.toml")]) == 2  # bad input
    assert "nope.toml" in capsys.readouterr().err
    assert main(["run", CH7, "--laps", "-1"]) == 2
    assert "--laps" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text((ROOT / "experiments" / "thesis_ch7.toml").read_text() + "\n[run]\nlapz = 2\n")
    assert main(["run", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "error" in err


@pytest.mark.slow
def test_bench_fullstack_quick_rows(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "fullstack", "--quick", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    rows = {r["scenario"]: r for r in res["rows"]}
    assert set(rows) == {"thesis_ch7", "thesis_ch7/est20Hz", "team3", "team5", "team10"}
    for r in rows.values():
        # shape only: timings are the benchmark's to report, not a test's to judge (a loaded machine can
        # even time the bare physics slower than the full stack)
        assert r["rtf"] > 0 and r["overhead"] > 0 and r["sim_s"] == pytest.approx(10.0)
        assert r["rtf_logged_base"] > 0 and r["foxglove_tables_cost"] > -1.0
        assert r["floor_overhead"] > 0 and r["floor_layers_overhead"] > 0 and r["floor_physics_overhead"] > 0
        assert r["run_physics_overhead"] > 0
        assert set(r["tick_us"]) == {"bare", "floor", "floor_physics", "floor_python", "stack", "stack_logged"}
        assert r["tick_us"]["floor_physics"] > 0 and r["stage_us"]["physics"] > 0
