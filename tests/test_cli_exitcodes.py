"""A run's exit status from its summary: one code per outcome, with a fixed precedence."""

from __future__ import annotations

import copy
import json
import subprocess
import sys
from pathlib import Path

import pytest

from hiercon_mj.commands.exitcodes import ExitCode, for_summary

ROOT = Path(__file__).resolve().parents[1]

OK = {
    "verdict": "completed", "interrupted": False, "spec_satisfied": True,
    "contracts": {"P1": {"holds": True, "governing": True}, "P2": {"holds": True, "governing": True},
                  "P3": {"holds": True, "governing": True},
                  "assumptions": {"A1.reference": {"holds": True}, "A2.start": {"holds": True}}, "blame": None},
}


def _with(**changes) -> dict:
    s = copy.deepcopy(OK)
    for path, value in changes.items():
        node = s
        keys = path.split("__")
        for k in keys[:-1]:
            node = node[k]
        node[keys[-1]] = value
    return s


@pytest.mark.parametrize(("summary", "code"), [
    (OK, ExitCode.OK),
    (_with(contracts__P1__holds=False), ExitCode.CONTRACT_VIOLATED),
    (_with(**{"contracts__assumptions__A1.reference": {"holds": False}}), ExitCode.CONTRACT_VIOLATED),
    (_with(spec_satisfied=False), ExitCode.SPEC_NOT_SATISFIED),
    (_with(spec_satisfied=False, contracts__P2__holds=False), ExitCode.SPEC_NOT_SATISFIED),
    (_with(verdict="no_plan", spec_satisfied=False), ExitCode.STOPPED),
    (_with(verdict="stalled", spec_satisfied=False), ExitCode.STOPPED),
    (_with(verdict="error", spec_satisfied=False), ExitCode.ERROR),
    (_with(verdict="interrupted", interrupted=True, spec_satisfied=False), ExitCode.INTERRUPTED),
])
def test_precedence(summary: dict, code: ExitCode) -> None:
    assert for_summary(summary) == code


def test_a_non_governing_thesis_p1_does_not_decide_in_hardware_mode() -> None:
    s = _with(contracts__P1={"holds": False, "governing": False})
    s["contracts"]["P1.hw"] = {"holds": True, "governing": True}
    assert for_summary(s) == ExitCode.OK
    s["contracts"]["P1.hw"]["holds"] = False
    assert for_summary(s) == ExitCode.CONTRACT_VIOLATED


@pytest.mark.slow
def test_hiercon_run_returns_the_code_of_its_summary(tmp_path: Path) -> None:
    out = tmp_path / "run"
    rc = subprocess.run([sys.executable, "-m", "hiercon_mj.cli", "run", str(ROOT / "experiments" / "lab_case1.toml"),
                         "--driver", "ideal", "--out", str(out), "--quiet", "--no-figures"],
                        capture_output=True, text=True, timeout=300).returncode
    s = json.loads((out / "summary.json").read_text())
    assert rc == int(for_summary(s)) == 0, (rc, s["verdict"], s["contracts"]["P1.hw"]["holds"])
    assert not s["contracts"]["P1"]["holds"] and not s["contracts"]["P1"]["governing"]


@pytest.mark.slow
def test_ctrl_c_inside_an_extension_import_is_an_interrupt(monkeypatch: pytest.MonkeyPatch) -> None:
    """A Ctrl-C during a native extension's import comes out as ImportError from KeyboardInterrupt (seen
    with scipy under a real SIGINT): the CLI still says interrupted and exits 130; a plain ImportError
    still propagates."""
    from hiercon_mj import cli
    from hiercon_mj.commands import plan

    def boom(args: object) -> int:
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as ki:
            raise ImportError("initialization failed") from ki

    monkeypatch.setattr(plan, "_main", boom)
    assert cli.main(["plan", str(ROOT / "experiments" / "thesis_ch7.toml")]) == ExitCode.INTERRUPTED

    def plain(args: object) -> int:
        raise ImportError("no module named x")

    monkeypatch.setattr(plan, "_main", plain)
    with pytest.raises(ImportError, match="no module named x"):
        cli.main(["plan", str(ROOT / "experiments" / "thesis_ch7.toml")])


@pytest.mark.slow
def test_no_plan_at_the_start_exits_5_like_no_plan_during_the_run(tmp_path: Path) -> None:
    """Issue 24 item 5: a run whose start has no accepting run exits 5 (STOPPED, the code of a run that
    loses its plan: ``for_summary`` of a ``no_plan`` summary), not 1. The fault: thesis_ch7's robot starts
    in the danger cell c22 (centre (0.375, 0.375) m on its 0.25 m grid), which ``G !d`` forbids."""
    from hiercon_mj.errors import NoPlanError
    from hiercon_mj.experiment import load_experiment
    from hiercon_mj.runtime.setup import plan_experiment

    text = (ROOT / "experiments" / "thesis_ch7.toml").read_text()
    assert "start = [0.2, 0.6]" in text
    path = tmp_path / "start_in_danger.toml"
    path.write_text(text.replace("start = [0.2, 0.6]", "start = [0.375, 0.375]"))
    # the fault is real: the start cell is c22, labelled d, and the planner finds no run from it
    exp = load_experiment(path)
    assert exp.workspace.labels["c22"] == "d" and "G !d" in exp.spec.formula
    with pytest.raises(NoPlanError, match=r"start valuation \['d', 'd_1'\] already violates"):
        plan_experiment(exp)
    out = tmp_path / "run"
    res = subprocess.run([sys.executable, "-m", "hiercon_mj.cli", "run", str(path), "--driver", "ideal",
                          "--out", str(out), "--quiet", "--no-figures"], capture_output=True, text=True, timeout=300)
    assert res.returncode == int(ExitCode.STOPPED) == int(for_summary({"verdict": "no_plan"})) == 5, res.stderr
    assert "verdict: no_plan - no plan at the start" in res.stdout and "already violates" in res.stdout, res.stdout
    assert "Traceback" not in res.stderr and not out.exists()
