"""``hiercon plan FILE [--json]``: the optimal accepting run of an experiment, per robot."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("plan", help="plan the optimal accepting run of an experiment (top layer only)")
    p.add_argument("file", help="experiment TOML file")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--verbose", action="store_true",
                   help="list every move removed by the reachability check (default: a summary by reason)")
    p.add_argument(
        "--no-check-transitions",
        action="store_true",
        help="skip the middle layer's N-step reachability filter (planning.check_transitions = false)",
    )
    p.set_defaults(func=_main)


def _main(args: argparse.Namespace) -> int:
    """Plan and print. The output is flushed here, so that a reader that went away (``| head``) raises
    inside the CLI's guard (exit 141, no traceback) rather than at the interpreter's exit."""
    from hiercon_mj.experiment import load_experiment  # here, not at module level: `plan --help` stays light
    from hiercon_mj.runtime.setup import planner_for

    t_start = time.perf_counter()
    exp = load_experiment(args.file)
    if args.no_check_transitions:
        exp = exp.replace(planning=dataclasses.replace(exp.planning, check_transitions=False))
    t0 = time.perf_counter()
    planner = planner_for(exp, base_dir=Path(args.file).parent)
    t_setup = (time.perf_counter() - t0) * 1e3
    start = planner.experiment_start(exp)
    plan = planner.plan(start)
    t_total = (time.perf_counter() - t_start) * 1e3
    removed = list(getattr(planner.transition_filter, "removed", []) or [])
    if args.json:
        out = plan.to_json()
        out["setup_ms"] = t_setup
        out["total_ms"] = t_total
        out["removed_transitions"] = [list(r) for r in removed]
        print(json.dumps(out, indent=2))
        sys.stdout.flush()
        return 0
    print(f"experiment {exp.name}: formula {plan.formula}")
    if exp.planning.check_transitions:
        print(f"transitions removed by the middle layer's reachability check: {len(removed)}"
              + ("" if args.verbose or not removed else " (--verbose lists them)"))
        if args.verbose:
            for ci, cj, reason in removed:
                print(f"  {ci} -> {cj}: {reason}")
        else:
            for line in summarise_removed(removed):
                print(f"  {line}")
    else:
        print("transition check: off (planning.check_transitions = false)")
    print(
        f"automaton: {plan.stats['automaton_states']} states; product: {plan.stats['product_states']} states"
        f" explored ({plan.stats['engine']} engine); plan in {plan.stats['time_ms']:.3g} ms"
        f" (setup incl. S3, sets and automaton {t_setup:.3g} ms; total {t_total:.3g} ms)"
    )
    print(
        f"cost {plan.cost:g} = prefix {plan.prefix_cost:g} + {plan.beta:g} * suffix {plan.suffix_cost:g}"
        f" ({plan.cost_kind}); lower bound {plan.stats['lower_bound']:g}, gap {plan.stats['gap']:.3g}"
        f" ({'optimal' if plan.stats.get('optimal') else 'certified bound'})"
    )
    if plan.stats.get("cpsat_wall_stopped"):
        print("warning: the wall-clock safety stop ended a CP-SAT solve before its deterministic budget"
              " (planning.time_limit): this plan may differ on another machine or run")
    laps = plan.stats.get("lap_search")
    if laps and "improved" not in laps:  # the CP-SAT and decomposition engines' report (lap tracks)
        print(f"lap tracks: {laps['laps']} (complete: {laps['complete']}); the plan's run takes {laps['passes']}"
              f" pass(es) before it is periodic; lower bound over {laps['lower_bound_over']}")
    elif laps:
        what = (f"cheaper than the product lasso's {laps['product_cost']:g}" if laps["improved"]
                else "no cheaper one")
        cover = "every run of one-pass period" if laps["complete"] else "not every run"
        skipped = f"; not searched: {laps['skipped']}" if laps["skipped"] else ""
        print(f"lap search: runs settling within {laps['laps']} pass(es) of the suffix ({cover}): {what}"
              f"{skipped}")
        for k, states in enumerate(plan.automaton_laps):
            print(f"  automaton on pass {k + 1} of the suffix: {states}, then {plan.automaton_suffix}")
    for name, r in plan.robots.items():
        print(f"  {name}: prefix {r.prefix}")
        print(f"  {' ' * len(name)}  suffix {r.suffix}  (repeated)")
    print(f"word: prefix {[sorted(x) for x in plan.word.prefix]}")
    print(f"      cycle  {[sorted(x) for x in plan.word.cycle]}")
    sys.stdout.flush()
    return 0


def summarise_removed(removed: list[tuple[str, str, str]], *, examples: int = 3) -> list[str]:
    """One line per kind of reason among the removed moves ``(from cell, to cell, reason)``: the count,
    the reason with the two cells written ``<from>`` and ``<to>``, and the first ``examples`` moves, in the order
    of ``removed`` (e.g. ``48 × union of <from> and <to> is not convex ...: c11 -> c22, c12 -> c21, ... (45 more)``)."""
    groups: dict[str, list[str]] = {}
    for ci, cj, reason in removed:
        kind = reason.replace(ci, "<from>").replace(cj, "<to>")
        groups.setdefault(kind, []).append(f"{ci} -> {cj}")
    lines = []
    for kind, moves in sorted(groups.items(), key=lambda kv: -len(kv[1])):
        more = f", ... ({len(moves) - examples} more)" if len(moves) > examples else ""
        lines.append(f"{len(moves)} × {kind}: {', '.join(moves[:examples])}{more}")
    return lines
