"""``report.md``'s specification line (issue 28 item 4): an interrupted run is not judged."""

from __future__ import annotations

from hiercon_mj.runtime.report import spec_status

DETAIL = "realised word of 142 configurations + 12 planned + cycle of 14: satisfies φ"


def test_an_interrupted_run_is_not_judged_and_says_what_is_known() -> None:
    # the summary of the reproducer (runtime/summary.py: spec_satisfied requires a completed verdict)
    s = {"verdict": "interrupted", "interrupted": True, "spec_satisfied": False, "spec_lasso_satisfied": True,
         "laps_completed": 10, "spec_detail": DETAIL}
    answer, why = spec_status(s)
    assert answer == "not judged" and why == f"the run was interrupted; the prefix so far: {DETAIL}"
    assert spec_status({**s, "verdict": "error", "interrupted": False})[0] == "not judged"


def test_complete_and_stopped_runs_are_judged() -> None:
    done = {"verdict": "completed", "spec_satisfied": True, "spec_lasso_satisfied": True, "laps_completed": 1,
            "spec_detail": DETAIL}
    assert spec_status(done) == ("yes", DETAIL)
    answer, why = spec_status({**done, "verdict": "duration", "spec_satisfied": False, "laps_completed": 0})
    assert answer == "no" and why.startswith("no lap completed; ")
    answer, why = spec_status({**done, "verdict": "stalled", "spec_satisfied": False, "laps_completed": 2})
    assert answer == "no" and why.startswith("the run stopped early (stalled); ")
    bad = {**done, "spec_satisfied": False, "spec_lasso_satisfied": False, "spec_detail": "... violates φ"}
    assert spec_status(bad) == ("no", "... violates φ")
