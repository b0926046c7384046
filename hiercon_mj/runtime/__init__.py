"""The hierarchy at run time: layers at their rates against any driver, run logs, verdicts and reports.

Public API::

    run_experiment(exp, *, out_dir, components=None, driver=None, events=(), log_wrapper=None, status=None,
                   progress=None, figures=None, base_dir=None, overwrite=False) -> RunResult
                                                                     # what `hiercon run` / `hiercon demo` call
    AtomicRunDir, check_out, require_complete                        # run directories (runtime.rundir)
    with_run_options(exp, *, driver, laps, duration, seed) -> Experiment
    Hierarchy(exp, components, driver, *, log, events, status).run() -> Outcome   # the loop itself
    build_components(exp) -> Components; make_driver(exp, workspace, kind); loop_rates(exp, driver)
    PlanExecutor                                                     # event-time plan stepping
    RunLogWriter, read_run(run_dir) -> RunLog, RunDirectory          # the MCAP log (format: runtime.log)
    build_summary(outcome, components, ...) -> (summary dict, verdicts)

Imports are lazy (``from hiercon_mj.runtime.runner import run_experiment``) so that reading a log does not
import the layers.
"""

from hiercon_mj.runtime.log import RunDirectory, RunLog, RunLogWriter, Topic, read_run

__all__ = ["RunDirectory", "RunLog", "RunLogWriter", "Topic", "read_run"]
