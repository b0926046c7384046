"""The ch. 8 columns table: labels from the sweep keys, "holds up to" = every seed of every a' <= a holds."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from hiercon_mj.experiments.ch8_columns import column_of, summarize, write_columns


def _row(a: float, seed: int, holds: bool, margin: float, **params: str) -> dict[str, str]:
    r = {"status": "ok", "seed": str(seed), "param.knobs.asymmetry": str(a), "contracts.P1.holds": str(holds),
         "contracts.P1.margin": str(margin), "spec_satisfied": "True"}
    r.update({f"param.{k.replace('__', '.')}": v for k, v in params.items()})
    return r


def test_columns_and_holds_up_to(tmp_path: Path) -> None:
    fixed = {"sim.compensation": ["manoeuvre"], "tracking.mode": "thesis", "sim.preset": "worn"}
    rows = [_row(0.0, 0, True, 0.002), _row(0.0, 1, True, 0.001), _row(0.1, 0, True, 0.0005),
            _row(0.1, 1, False, -0.003), _row(0.2, 0, True, 0.001), _row(0.2, 1, True, 0.001)]
    assert column_of(rows[0], fixed) == "thesis + compensation"
    assert column_of(_row(0, 0, True, 0, sim__wheel_loop="pi", sim__compensation_predict="True"), fixed) == \
        "thesis + compensation (latency-aware) + PI wheel loop"
    assert column_of(_row(0, 0, True, 0, tracking__mode="hardware"), {}) == "go-to-point fallback"
    cells = summarize(rows, fixed)["thesis + compensation"]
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
    assert "| worn | thesis + compensation | 0 | 0.2 | +1.0, -3.0, +1.0 |" in table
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
