"""The ch. 8 columns table: labels from the sweep keys, "holds up to" = every seed of every a' <= a holds."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from hiercon_mj.experiments.ch8_columns import column_of, law_of, summarize, write_columns

#: The project's thesis-mode law with hiercon_mj/tracking/config.py's defaults (low_speed "smooth", kd 4.0,
#: align, align_start, park, reverse all True).
LAW = "[smooth 1/v, Kd 4, heading gate, restart, park, reverse]"


def _row(a: float, seed: int, holds: bool, margin: float, **params: str) -> dict[str, str]:
    r = {"status": "ok", "seed": str(seed), "param.knobs.asymmetry": str(a), "contracts.P1.holds": str(holds),
         "contracts.P1.margin": str(margin), "spec_satisfied": "True"}
    r.update({f"param.{k.replace('__', '.')}": v for k, v in params.items()})
    return r


def test_columns_and_holds_up_to(tmp_path: Path) -> None:
    fixed = {"sim.compensation": ["manoeuvre"], "tracking.mode": "thesis", "sim.preset": "worn"}
    rows = [_row(0.0, 0, True, 0.002), _row(0.0, 1, True, 0.001), _row(0.1, 0, True, 0.0005),
            _row(0.1, 1, False, -0.003), _row(0.2, 0, True, 0.001), _row(0.2, 1, True, 0.001)]
    assert column_of(rows[0], fixed) == f"thesis + compensation {LAW}"
    assert column_of(_row(0, 0, True, 0, sim__wheel_loop="pi", sim__compensation_predict="True"), fixed) == \
        f"thesis + compensation (latency-aware) + PI wheel loop {LAW}"
    assert column_of(_row(0, 0, True, 0, tracking__mode="hardware"), {}) == "go-to-point fallback"
    cells = summarize(rows, fixed)[f"thesis + compensation {LAW}"]
    assert cells[0.1]["p1_holds"] is False and cells[0.1]["margin"] == -0.003  # the worst seed decides
    sweep = tmp_path / "s"
    sweep.mkdir()
    (sweep / "sweep.json").write_text(json.dumps({"fixed": fixed}))
    with (sweep / "results.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    table = write_columns(tmp_path / "out", [sweep / "results.csv"]).read_text()
    # P1 broke at a = 0.1 (seed 1), so it holds up to 0 only, although a = 0.2 holds again
    assert f"| worn | thesis + compensation {LAW} | 0 | 0.2 | +1.0, -3.0, +1.0 |" in table
    assert (tmp_path / "out" / "columns.png").stat().st_size > 1000


@pytest.mark.slow
def test_command_line_refuses_a_missing_results_file_by_name(tmp_path, capsys) -> None:
    import pytest

    from hiercon_mj.experiments.ch8_columns import main

    with pytest.raises(SystemExit) as exc:
        main([str(tmp_path / "out"), str(tmp_path / "nope.csv")])
    assert exc.value.code == 2 and "nope.csv" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0 and "results" in capsys.readouterr().out


def test_the_thesis_law_column_names_its_law() -> None:
    """experiments/ch8_thesis_law.toml's fixed keys (read from the file) give the thesis's own law."""
    import tomllib

    from hiercon_mj.resources import scenario_path

    path = Path(scenario_path("lab_case1")).parent / "ch8_thesis_law.toml"
    fixed = tomllib.loads(path.read_text())["fixed"]
    row = _row(0.0, 0, True, 0.001)
    assert law_of(row, fixed) == "floor 1/v, Kd 1.6"
    assert column_of(row, fixed) == "thesis mode [floor 1/v, Kd 1.6]"
    # a swept law key overrides the fixed one
    assert law_of(_row(0.0, 0, True, 0.0, tracking__kd="4.0"), fixed) == "floor 1/v, Kd 4"
