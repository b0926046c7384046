"""End-of-run verdicts and metrics: ``summary.json`` (and the data behind ``report.md`` and the figures).

``summary.json`` keys::

    experiment, driver, mode, seed, verdict ("completed", "duration", "interrupted", "timeout", "stalled",
    "no_plan", "unrecoverable", "error"), message, interrupted (bool),
    spec_satisfied      the realised team word u (truth, eventified) continued by the rest of the current
                        lap and the plan's cycle v, u·v^ω, satisfies φ by hiercon_mj.spec.evaluate, AND at
                        least one lap (one full pass of v) was realised
    spec_lasso_satisfied   the first half alone (the word check, without the lap requirement)
    laps_completed, steps_completed, replans [{t, reason}],
    contracts: {P1, P2, P3: {holds, margin [m], first_violation_s, layer, detail, ...},
                assumptions: {A1.reference, A1.actuation, A1.start (thesis mode), A2.transitions,
                              A2.start: {...}},
                blame: {contract, layer, t} | null}         # the guarantee that broke first
    metrics: {tracking_rms_m, tracking_max_m   L∞ distance plant ↔ T_T(x_m) (the P1 signal) [m]
              reference_rms_m, reference_max_m Euclidean distance plant ↔ the tracker's reference [m]
              mpc_solve_ms {median, p95, max, count}, mpc_failures,
              wall_s, sim_s, rtf (sim_s / wall_s), build_s {...}, estimate_error_max_m (estimate vs
              truth), pose_dropouts, singular_steps,
              holds, deadlocks_released, settle_holds (robot-periods held for A1.start), order_holds,
              stray_brakes, rest_holds, idle_fraction (mean over robots of the fraction of middle-layer
              periods a robot was not executing a move), idle_fraction_robots, team_execution
              (run.team_execution, the coupling of each plan, precedence holds by kind),
              monitor_source ("truth" | "estimate")}
    plan: the initial plan (robots' prefix/suffix, cost), plans_used
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from hiercon_mj.contracts.monitors import (
    Verdict,
    blame,
    check_bound,
    check_p1,
    check_p2,
    check_p3,
    check_start,
    check_transitions,
    combine,
)
from hiercon_mj.contracts.signals import eventify
from hiercon_mj.runtime.hierarchy import Outcome
from hiercon_mj.runtime.setup import Components, start_condition


def contract_verdicts(outcome: Outcome, components: Components) -> dict[str, Verdict]:
    """Every contract and assumption verdict of a finished run (see :mod:`hiercon_mj.contracts.monitors`)."""
    exp = components.experiment
    ws = components.workspace
    delta = float(exp.mpc.delta)
    eps = exp.run.p1_epsilon
    N = exp.mpc.horizon
    rec = outcome.record
    sample_tol = 0.25 * outcome.rates.estimator
    p1s, eps_list, cmds, tracks = [], [], {}, {}
    ref_speed_t, ref_speed, act_t, act = [], [], [], []
    half_l = 0.5 * exp.tracking.wheel_base
    for name, r in rec.robots.items():
        a = r.arrays()
        res = check_p1(a["plant_t"], a["plant_xy"], a["mid_t"], a["mid_state"][:, :2], a["mid_piece"],
                       delta=delta, epsilon=eps, sample_tol=sample_tol)
        p1s.append(_named(res.verdict, f"{name}: "))
        eps_list.extend(ep.build() for ep in r.episodes)
        cmds[name] = r.commands
        tracks[name] = (a["plant_t"], a["plant_xy"])
        ref_speed_t.append(a["trk_t"])
        ref_speed.append(np.linalg.norm(a["ref_dp"], axis=1) if len(a["ref_dp"]) else np.zeros(0))
        act_t.append(a["trk_t"])
        act.append(np.abs(a["cmd_v"]) + np.abs(a["cmd_w"]) * half_l)
    inv = components.sets

    def in_inv(cell: str, x: np.ndarray) -> bool:
        A, b = inv.invariant_hrep(cell)
        return bool(np.all(A @ x <= b + 1e-7))

    hardware = exp.tracking.mode == "hardware"
    p1hw = None
    if hardware:
        from hiercon_mj.contracts.goto import GotoLaw, check_goto, geometric_limit

        k_a = min(exp.run.goto_lookahead, N)
        law = GotoLaw.from_config(exp.tracking)
        eps_geo = geometric_limit(ws, components.sets.target, delta)
        hw = []
        for name, r in rec.robots.items():
            a = r.arrays()
            v = check_goto(a["plant_t"], a["plant_xy"], a["mid_t"], a["mid_state"][:, :2], a["mid_piece"],
                           period=float(exp.mpc.period), lookahead=k_a, law=law, epsilon_geo=eps_geo,
                           mid_heading=a["mid_heading"] if len(a["mid_heading"]) == len(a["mid_t"]) else None,
                           sample_tol=sample_tol, sample_tol_m=delta)
            hw.append(_named(v, f"{name}: "))
        p1hw = combine("P1.hw", hw, layer="bottom")
        # the go-to-point's reference is the look-ahead target: its speed is the mid-level step per period
        ref_speed_t, ref_speed = [], []
        for r in rec.robots.values():
            a = r.arrays()
            if len(a["mid_t"]) > 1:
                same = a["mid_piece"][1:] == a["mid_piece"][:-1]
                step = np.linalg.norm(np.diff(a["mid_state"][:, :2], axis=0), axis=1) / float(exp.mpc.period)
                ref_speed_t.append(a["mid_t"][1:][same])
                ref_speed.append(step[same])
    p2 = check_p2(eps_list, ws, delta=delta, horizon=N, in_target_invariant=in_inv)
    plan_checks = [(p["t"], bool(p["satisfies"]), exp.spec.formula or "the automaton")
                   for p in outcome.record.plans if p.get("satisfies") is not None]
    p3 = check_p3(tracks, cmds, ws, plan_checks=plan_checks,
                  exclusive_cells=exp.planning.forbid_collisions and len(rec.robots) > 1)
    speed_limit = float(exp.tracking.wheel_speed_max)
    if hardware:
        a1r = check_bound("A1.reference", "middle", np.concatenate(ref_speed_t or [np.zeros(0)]),
                          np.concatenate(ref_speed or [np.zeros(0)]), float(exp.tracking.goto_v_max), unit="m/s",
                          what="go-to-point target speed |x_m((k+1)T) - x_m(kT)| / T (vs goto_v_max)")
    else:
        a1r = check_bound("A1.reference", "middle", np.concatenate(ref_speed_t), np.concatenate(ref_speed),
                          speed_limit, unit="m/s", what="reference speed |dp/dt|")
    a1a = check_bound("A1.actuation", "plant", np.concatenate(act_t), np.concatenate(act), speed_limit,
                      unit="m/s", what="wheel speed demanded |v| + |omega| L/2")
    allowed = components.transition_filter or (lambda ci, cj: ws.touching(ci, cj))
    a2 = check_transitions(cmds, allowed)
    a2s = _start_in_invariant(eps_list, in_inv)
    out = {"P1": combine("P1", p1s, layer="bottom"), "P2": p2, "P3": p3,
           "A1.reference": a1r, "A1.actuation": a1a, "A2.transitions": a2, "A2.start": a2s}
    cond = start_condition(exp)
    if cond is not None:
        starts = sorted((x for r in rec.robots.values() for x in r.starts), key=lambda x: x.t)
        rest = [x for x in starts if cond.from_rest(x)]
        moving = [cond.certificate_margin(x) for x in starts if not cond.from_rest(x)]
        v = check_start(rest, cond.margin, what=cond.describe())
        out["A1.start"] = dataclasses.replace(v, extra={
            **v.extra, "moving_starts": len(moving), "moving_margin": min(moving) if moving else None})
        out["A1.handover"] = check_start(
            [x for x in starts if not cond.from_rest(x)], cond.turn_margin, name="A1.handover", unit="rad",
            what=f"a moving hand-over turns at most {math.degrees(cond.max_turn):.0f} deg from x_m's velocity")
    if p1hw is not None:
        out["P1.hw"] = p1hw
    return out


def governing(verdicts: dict[str, Verdict], mode: str) -> list[str]:
    """The contracts a run is judged by: P1 (thesis mode) or P1.hw (hardware mode), P2, P3, the assumptions.

    In hardware mode the thesis's P1 is still monitored and reported (labelled ``"governing": false``) so
    that the ch. 8 comparison stays visible, but the go-to-point controller never promised it."""
    skip = "P1" if mode == "hardware" and "P1.hw" in verdicts else None
    return [k for k in verdicts if k != skip]


def _start_in_invariant(episodes: list[Any], in_inv: Any) -> Verdict:
    """``A2.start``: when each command reaches the middle layer, x_m is in C_pi (thesis section 5-3-2).

    Provided by the middle layer itself (P2 of the previous command ends in C_pj) and by the runtime's
    re-initialisation after a replan (into p ⊖ B_δ at rest)."""
    bad = [(float(ep.t[0]), ep) for ep in episodes if len(ep.t) and not in_inv(ep.source, ep.states[0])]
    n = sum(1 for ep in episodes if len(ep.t))
    first = min(bad, key=lambda x: x[0]) if bad else None
    detail = (f"{len(bad)}/{n} commands started outside C_pi, first: {first[1].robot} "
              f"{first[1].source}->{first[1].target} at t = {first[0]:.2f} s" if first else
              f"{n} commands, the mid-level state was in C_pi at each")
    return Verdict("A2.start", "middle", not bad, None, first[0] if first else None, unit="", samples=n,
                   detail=detail)


def _named(v: Verdict, prefix: str) -> Verdict:
    import dataclasses

    return dataclasses.replace(v, detail=prefix + v.detail)


def realised_word(outcome: Outcome) -> list[tuple[str | None, ...]]:
    """The eventified team configurations the plant went through (truth where the driver has it)."""
    return eventify([cells for _, cells in outcome.record.team_cells])


def spec_check(outcome: Outcome, components: Components) -> tuple[bool | None, str]:
    """(u·v^ω satisfies φ, explanation) for the realised word u continued by the plan (see module doc)."""
    from hiercon_mj.spec import evaluate

    exp = components.experiment
    formula = exp.spec.formula
    if not formula:
        return None, "no formula text (HOA input): the realised word is not evaluated"
    word = realised_word(outcome)
    if not word or any(c is None for cfg in word for c in cfg):
        return False, "the plant left every cell"
    ex = outcome.executor
    if ex is None:
        return False, "no plan"
    cont = eventify([*word, *ex.remaining_cycle()])
    cycle = list(ex.suffix)
    planner = components.planner
    try:
        u = [planner.valuation(c) for c in cont]
        v = [planner.valuation(c) for c in cycle]
    except Exception as exc:  # a configuration the team system forbids (two robots in a cell)
        return False, f"realised configuration not representable: {exc}"
    ok = bool(evaluate(formula, u, v))
    return ok, (f"realised word of {len(word)} configurations + {len(cont) - len(word)} planned + cycle of "
                f"{len(cycle)}: {'satisfies' if ok else 'violates'} φ")


def _solve_stats(outcome: Outcome) -> dict[str, Any]:
    s = np.concatenate([np.asarray(r.solve_s, dtype=float) for r in outcome.record.robots.values()] or [[]])
    ok = [x for r in outcome.record.robots.values() for x in r.solve_ok]
    failures = int(len(ok) - sum(ok))
    if len(s) == 0:  # the same keys as with solves: a sweep's table has the same columns either way
        return {"median": None, "p95": None, "max": None, "count": 0, "failures": failures}
    return {"median": float(np.median(s) * 1e3), "p95": float(np.percentile(s, 95) * 1e3),
            "max": float(s.max() * 1e3), "count": int(len(s)), "failures": failures}


def tracking_errors(outcome: Outcome, components: Components) -> dict[str, dict[str, Any]]:
    """Per robot, the P1 signals for the figures and the metrics (lengths in m, times in s).

    Keys: ``t`` ``(n,)`` plant times and ``deviation`` ``(n,)`` L∞ distance to T_T(x_m) (NaN where no
    mid-level segment covers t); ``trk_t`` / ``ref_error`` ``(k,)`` Euclidean distance to the tracker's
    reference; ``sample_t`` / ``sample_dev`` ``(s,)`` L∞ distance to x_m at the samples t = kT; ``delta``,
    ``epsilon`` (floats); ``margin`` (this robot's P1 margin, None if nothing was checked), ``t_worst`` and
    ``worst`` (the time and the distance where that margin is attained, None likewise).
    """
    out = {}
    exp = components.experiment
    delta = float(exp.mpc.delta)
    eps = delta if exp.run.p1_epsilon is None else float(exp.run.p1_epsilon)
    sample_tol = 0.25 * outcome.rates.estimator
    for name, r in outcome.record.robots.items():
        a = r.arrays()
        p1 = check_p1(a["plant_t"], a["plant_xy"], a["mid_t"], a["mid_state"][:, :2], a["mid_piece"],
                      delta=delta, epsilon=eps, sample_tol=sample_tol)
        ref_err = np.linalg.norm(a["trk_plant"] - a["ref_p"], axis=1) if len(a["trk_t"]) else np.zeros(0)
        st, sd = _sample_deviations(a["plant_t"], a["plant_xy"], a["mid_t"], a["mid_state"][:, :2], sample_tol)
        dev = p1.deviation
        t_worst = worst = None
        if p1.verdict.margin is not None:
            by_dev = delta - (float(np.nanmax(dev)) if np.isfinite(dev).any() else 0.0)
            by_sample = eps - (float(sd.max()) if len(sd) else 0.0)
            if by_dev <= by_sample and np.isfinite(dev).any():
                k = int(np.nanargmax(dev))
                t_worst, worst = float(a["plant_t"][k]), float(dev[k])
            elif len(sd):
                k = int(np.argmax(sd))
                t_worst, worst = float(st[k]), float(sd[k])
        out[name] = {"t": a["plant_t"], "deviation": dev, "trk_t": a["trk_t"], "ref_error": ref_err,
                     "sample_t": st, "sample_dev": sd, "delta": delta, "epsilon": eps,
                     "margin": p1.verdict.margin, "t_worst": t_worst, "worst": worst}
    return out


def _sample_deviations(plant_t: np.ndarray, plant_xy: np.ndarray, mid_t: np.ndarray, mid_xy: np.ndarray,
                       tol: float) -> tuple[np.ndarray, np.ndarray]:
    """``(times (s,), L∞ distances (s,))`` of the plant to each mid-level sample x_m[k] at t_k (the plant
    sample within ``tol`` s of t_k; samples without one are skipped)."""
    pt = np.asarray(plant_t, dtype=float)
    pxy = np.asarray(plant_xy, dtype=float).reshape(-1, 2)
    ts, ds = [], []
    if len(pt) == 0:
        return np.zeros(0), np.zeros(0)
    for tk, xk in zip(np.asarray(mid_t, dtype=float), np.asarray(mid_xy, dtype=float).reshape(-1, 2), strict=True):
        j = int(np.clip(np.searchsorted(pt, tk), 1, len(pt) - 1)) if len(pt) > 1 else 0
        j = j - 1 if len(pt) > 1 and abs(pt[j - 1] - tk) <= abs(pt[j] - tk) else j
        if abs(pt[j] - tk) <= tol:
            ts.append(float(tk))
            ds.append(float(np.max(np.abs(pxy[j] - xk))))
    return np.asarray(ts), np.asarray(ds)


def build_summary(outcome: Outcome, components: Components, *, driver_name: str, wall_total_s: float,
                  extra: dict[str, Any] | None = None) -> tuple[dict[str, Any], dict[str, Verdict]]:
    """The ``summary.json`` object (see the module docstring) and the verdict objects."""
    exp = components.experiment
    verdicts = contract_verdicts(outcome, components)
    spec_ok, spec_detail = spec_check(outcome, components)
    errs = tracking_errors(outcome, components)
    dev = np.concatenate([e["deviation"][~np.isnan(e["deviation"])] for e in errs.values()] or [[]])
    ref = np.concatenate([e["ref_error"] for e in errs.values()] or [[]])
    judged = governing(verdicts, exp.tracking.mode)
    first = blame([verdicts[k] for k in judged])
    contracts: dict[str, Any] = {k: {**verdicts[k].to_json(), "governing": k in judged}
                                 for k in ("P1", "P1.hw", "P2", "P3") if k in verdicts}
    if "P1.hw" in verdicts:
        contracts["P1"]["label"] = "thesis P1 (feedback-linearization tube; not promised by the go-to-point)"
    contracts["assumptions"] = {k: v.to_json() for k, v in verdicts.items() if k.startswith("A")}
    contracts["blame"] = (None if first is None else
                          {"contract": first.name, "layer": first.layer, "t": first.first_violation_s,
                           "detail": first.detail})
    rec = outcome.record
    plan0 = components.plan
    laps = outcome.laps
    summary = {
        "experiment": exp.name,
        "driver": driver_name,
        "mode": exp.tracking.mode,
        "seed": exp.run.seed,
        "verdict": outcome.verdict,
        "message": outcome.message,
        "interrupted": outcome.verdict == "interrupted",
        "spec_satisfied": bool(spec_ok) and laps >= 1 and outcome.verdict in ("completed", "duration"),
        "spec_lasso_satisfied": spec_ok,
        "spec_detail": spec_detail,
        "laps_completed": laps,
        "steps_completed": outcome.steps,
        "replans": [{"t": t, "reason": why} for t, why in rec.replans],
        "contracts": contracts,
        "metrics": {
            "tracking_rms_m": _f(np.sqrt(np.mean(dev**2))) if len(dev) else None,
            "tracking_max_m": _f(dev.max()) if len(dev) else None,
            "reference_rms_m": _f(np.sqrt(np.mean(ref**2))) if len(ref) else None,
            "reference_max_m": _f(ref.max()) if len(ref) else None,
            "mpc_solve_ms": _solve_stats(outcome),
            "wall_s": outcome.wall_s,
            "wall_total_s": wall_total_s,
            "sim_s": outcome.t_end,
            "rtf": outcome.t_end / outcome.wall_s if outcome.wall_s > 0 else None,
            "build_s": dict(components.build_time_s),
            "estimate_error_max_m": _estimate_error(outcome),
            "pose_dropouts": sum(r.pose_invalid for r in rec.robots.values()),
            "pose_samples": sum(r.pose_samples for r in rec.robots.values()),
            "singular_steps": sum(r.singular for r in rec.robots.values()),
            "holds": rec.holds,
            "deadlocks_released": rec.deadlocks_released,
            "settle_holds": rec.settle_holds,
            "order_holds": rec.order_holds,
            "stray_brakes": rec.stray_brakes,
            "rest_holds": rec.rest_holds,
            "lap_times_s": rec.lap_times,
            "idle_fraction": _f(np.mean(list(rec.idle_fraction.values()))) if rec.idle_fraction else None,
            "idle_fraction_robots": dict(rec.idle_fraction),
            "team_execution": dict(rec.team_execution),
            "monitor_source": "truth" if outcome.truth else "estimate",
        },
        "rates": outcome.rates.to_json(),
        "plan": {
            "robots": {n: {"prefix": rp.prefix, "suffix": rp.suffix} for n, rp in plan0.robots.items()},
            "cost": plan0.cost,
            "formula": plan0.formula,
        },
        "plans_used": len(rec.plans),
        **(extra or {}),
    }
    return summary, verdicts


def _estimate_error(outcome: Outcome) -> float | None:
    """Largest Euclidean distance [m] between the estimate and the truth (None without truth)."""
    if not outcome.truth:
        return None
    worst = 0.0
    for r in outcome.record.robots.values():
        a = r.arrays()
        if len(a["plant_xy"]):
            worst = max(worst, float(np.max(np.linalg.norm(a["plant_xy"] - a["est_xy"], axis=1))))
    return worst


def _f(x: float) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None
