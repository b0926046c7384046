"""``hiercon demo [--out DIR] [--driver mujoco|ideal]``: the thesis's ch. 7 scenario on MuJoCo, headless.

One lap of ``experiments/thesis_ch7.toml`` (the copy packaged with hiercon_mj when the repository's is not
found) through the whole hierarchy, with the contract verdicts, figures and report written to a run
directory. The README's main job command; run again with the same ``--out`` it replaces the previous
run there (never a directory that does not hold a run), so the quick start can be repeated.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from hiercon_mj.drivers.registry import driver_names
from hiercon_mj.resources import scenario_path


def register(sub: argparse._SubParsersAction) -> None:
    from hiercon_mj.commands.exitcodes import EPILOG

    p = sub.add_parser("demo", help="thesis ch. 7 on MuJoCo: one lap, contract verdicts, report", epilog=EPILOG,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", help="run directory (default: runs/thesis_ch7-demo-<time>); a previous run there is "
                                 "replaced")
    p.add_argument("--driver", choices=driver_names(simulated=True), default="mujoco",
                   help="a simulated driver (default mujoco)")
    p.add_argument("--laps", type=int, default=1, help="completed suffix cycles (default 1)")
    p.add_argument("--seed", type=int, default=0, help="seed of every random process")
    p.add_argument("--quiet", action="store_true", help="no status lines or progress bar")
    p.add_argument("--view", action="store_true", help="live meshcat view of the run (prints its URL)")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    import sys

    from hiercon_mj.commands.run import check_run_options, execute
    from hiercon_mj.experiment import load_experiment
    from hiercon_mj.runtime.log import SUMMARY_NAME, default_run_dir
    from hiercon_mj.runtime.runner import with_run_options

    check_run_options(laps=args.laps, duration=None)
    path = scenario_path("thesis_ch7")
    exp = with_run_options(load_experiment(path), driver=args.driver, laps=args.laps, seed=args.seed)
    out = Path(args.out) if args.out else default_run_dir("runs", f"{exp.name}-demo", seed=exp.run.seed)
    if (out / SUMMARY_NAME).is_file() or (out / "log.mcap").is_file():
        print(f"hiercon demo: replacing the previous run in {out} when this one is complete", file=sys.stderr)
    return execute(exp, out, quiet=args.quiet, base_dir=path.parent, view=args.view, force=True)
