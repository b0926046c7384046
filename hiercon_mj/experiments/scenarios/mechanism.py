"""The mechanism class of each failure of a run, computed from the run's own log (``log.mcap``).

A *failure* is a governing contract or assumption that was violated (P1, P1.hw, P2, P3, A1.*, A2.*, from
``summary.json``), a run that ended early (``no_plan``, ``stalled``, ``timeout``, ``unrecoverable``,
``error``), or a completed run whose specification was not satisfied. For a violated contract the
mechanism is read off the *move* in force at its first violation, for the robot the live ``/contracts``
event names (the first robot otherwise):

* the move starts at the first MPC solve (``/robot/{r}/mpc``) of the run of solves with the same
  transition that contains the violation time;
* at that start: the plant's speed [m/s] (ground truth ``pose_true``, else the estimate; finite difference
  over the last pose period), its heading error [rad] against the direction of the MPC's first planned
  motion (``states`` of that solve), x_m's speed [m/s] (the solve's ``state``), the time since the last
  replan (``/plan`` event ``replan``), and the infeasible solves between the start and the violation.

The robot: the one the live ``/contracts`` event names (P1, P2, P3); for the assumptions A1.* (no live
events) the one whose signal peaks at the violation (wheel demand, reference speed).

Classes, first match wins: ``shared_cell`` (P3 only: two robots in one cell at the violation, from the
``/robot/{r}/cell`` topics), ``mpc_infeasible`` (an infeasible solve in the move), ``reinit_after_replan``
(a replan within one MPC period before the move's start, or during the move: x_m was re-initialised),
``moving_turn`` / ``moving_handover`` (x_m still moved faster than the stack's slow speed, 20 mm/s, when the
move began — a moving hand-over, ``A1.handover`` — turning more / at most ``run.handover_max_turn_deg``
from x_m's velocity towards the end of the first planned motion), ``rolling_start`` (x_m at rest but the
plant moved faster than ``tracking.v_min`` when the move started), ``facing_away``
(heading error > π/2 at the start), ``other``. Runs that ended early are classed by their verdict:
``no_plan``, ``stalled_or_timeout``, ``unrecoverable``, ``error``; a completed run whose specification is
not satisfied has the failure ``spec`` (beside its contract failures), of class ``interleaving`` when the
plant went through a team configuration whose valuation no planned configuration has (robots changing
cells one after another within one synchronous team step, :func:`unplanned_configuration`), else
``spec_unsatisfied``.
"""

from __future__ import annotations

import collections
import dataclasses
import math
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

MECHANISMS: tuple[str, ...] = (
    "shared_cell", "mpc_infeasible", "reinit_after_replan", "moving_turn", "moving_handover", "rolling_start",
    "facing_away", "other",
    "no_plan", "stalled_or_timeout", "unrecoverable", "error", "interleaving", "spec_unsatisfied",
)
_VERDICT_CLASS = {"no_plan": "no_plan", "stalled": "stalled_or_timeout", "timeout": "stalled_or_timeout",
                  "unrecoverable": "unrecoverable", "error": "error"}
#: Contracts a run is judged by, besides the assumptions ``A*`` (P1 only in thesis mode: hardware mode is
#: judged by P1.hw, :func:`hiercon_mj.runtime.summary.governing`).
_CONTRACTS = ("P1", "P1.hw", "P2", "P3")


@dataclasses.dataclass(frozen=True)
class Failure:
    """One failure of a run and its mechanism (units: s, m/s, rad, m).

    ``robot``/``move``/… are None for run-level failures (no plan, stall) or where the log lacks them.
    """

    failure: str
    mechanism: str
    t_s: float | None = None
    margin: float | None = None
    robot: str | None = None
    move: str | None = None
    move_start_s: float | None = None
    plant_speed_m_s: float | None = None
    heading_error_rad: float | None = None
    xm_speed_m_s: float | None = None
    since_replan_s: float | None = None
    mpc_failures: int | None = None
    detail: str = ""

    def to_json(self) -> dict[str, Any]:
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                for k, v in dataclasses.asdict(self).items()}


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def failing_contracts(summary: Mapping[str, Any]) -> list[tuple[str, Mapping[str, Any]]]:
    """``(name, verdict json)`` of every governing contract and assumption that was violated, by first
    violation time."""
    c = summary.get("contracts") or {}
    out = [(k, c[k]) for k in _CONTRACTS if isinstance(c.get(k), Mapping) and c[k].get("holds") is False
           and c[k].get("governing", True)]
    out += [(k, v) for k, v in (c.get("assumptions") or {}).items()
            if isinstance(v, Mapping) and v.get("holds") is False]
    return sorted(out, key=lambda kv: (kv[1].get("first_violation_s") is None, kv[1].get("first_violation_s") or 0.0))


def _violating_robot(log: Any, contract: str, t: float | None) -> str | None:
    """The robot of the live ``/contracts`` violation event of ``contract`` nearest ``t``."""
    best: tuple[float, str] | None = None
    for m in log.topic("/contracts").messages:
        if m.get("event") != "violation" or m.get("contract") != contract or not m.get("robot"):
            continue
        d = abs(float(m["t"]) - t) if t is not None else float(m["t"])
        if best is None or d < best[0]:
            best = (d, str(m["robot"]))
    return best[1] if best else None


def _robot_at_peak(log: Any, contract: str, t: float, robots: list[str]) -> str | None:
    """For the assumptions without live events: the robot whose A1 signal peaks at the tracker tick
    nearest ``t`` — wheel demand |v| + |ω| L/2 (``unicycle``, L from ``/run/info``) for ``A1.actuation``,
    reference speed (``reference``) for ``A1.reference``."""
    half_l = 0.5 * float(log.info.get("wheel_base") or 0.0) if hasattr(log, "info") else 0.0
    best: tuple[float, str] | None = None
    for r in robots:
        if contract == "A1.actuation":
            tp = log.robot(r, "unicycle")
            if not len(tp):
                continue
            sig = np.abs(tp["v"]) + np.abs(tp["omega"]) * half_l
        elif contract == "A1.reference":
            tp = log.robot(r, "reference")
            if not len(tp):
                continue
            sig = np.hypot(tp["vx"], tp["vy"])
        else:
            return None
        near = np.abs(tp.t - t) <= 0.051
        if near.any():
            v = float(np.nanmax(sig[near]))
            if best is None or v > best[0]:
                best = (v, r)
    return best[1] if best else None


def shared_cells(log: Any, t: float, robots: list[str]) -> list[str]:
    """The robots that share a cell with another robot at time ``t`` [s] (``/robot/{r}/cell``: the plant's
    cell, changed at each message's time)."""
    where: dict[str, str] = {}
    for r in robots:
        msgs = [m for m in log.robot(r, "cell").messages if float(m["t"]) <= t + 1e-9]
        if msgs and msgs[-1].get("cell"):
            where[r] = str(msgs[-1]["cell"])
    cells = collections.Counter(where.values())
    return [r for r in robots if r in where and cells[where[r]] > 1]


def _full_letter(cfg: tuple[str, ...], labels: Mapping[str, str | None]) -> frozenset[str]:
    """The valuation of a team configuration: ``l_i`` for robot i in an ``l`` cell, and ``l`` (team level)."""
    out = set()
    for i, c in enumerate(cfg, 1):
        lab = labels.get(c)
        if lab:
            out |= {f"{lab}_{i}", lab}
    return frozenset(out)


def unplanned_configuration(log: Any, robots: list[str]) -> tuple[float, tuple[str, ...], frozenset[str]] | None:
    """The first team configuration the plant went through whose valuation (the letter of the realised
    word, over the propositions of ``/run/info``'s formula) no planned configuration has: (time [s],
    cells in robot order, the letter), or None.

    Read from ``/robot/{r}/cell`` against the ``/plan`` messages' ``team_prefix``/``team_suffix`` and the
    cell labels of ``/run/info``. The top layer advances the team one synchronous step at a time, but each
    robot changes cells when its own plant does, so a letter the plan never had can appear in between."""
    info = getattr(log, "info", {}) or {}
    labels = {c.get("name"): c.get("label") for c in info.get("cells", [])}
    props = set(re.findall(r"[A-Za-z_][A-Za-z0-9_]*", str(info.get("formula") or ""))) - {"G", "F", "X", "U", "W",
                                                                                        "R", "M", "true", "false"}

    def _letter(cfg: tuple[str, ...], labels: Mapping[str, str | None]) -> frozenset[str]:
        full = _full_letter(cfg, labels)
        return full & props if props else full

    planned = {_letter(tuple(c), labels) for m in log.topic("/plan").messages if m.get("success", True)
               for c in [*(m.get("team_prefix") or []), *(m.get("team_suffix") or [])]}
    if not planned or not robots:
        return None
    events = sorted((float(m["t"]), robots.index(r), m.get("cell")) for r in robots
                    for m in log.robot(r, "cell").messages)
    where: dict[int, Any] = {}
    for t, i, cell in events:
        where[i] = cell
        if len(where) == len(robots) and all(where.values()):
            cfg = tuple(str(where[k]) for k in range(len(robots)))
            letter = _letter(cfg, labels)
            if letter not in planned:
                return t, cfg, letter


def move_features(log: Any, robot: str, t: float, *, period: float) -> dict[str, Any]:
    """What the log says about ``robot``'s move in force at time ``t`` [s] (module docstring): ``move``
    ("ci->cj"), ``move_start_s``, ``plant_speed_m_s``, ``heading_error_rad``, ``xm_speed_m_s``,
    ``since_replan_s``, ``mpc_failures``, ``replan_in_move`` (bool). Empty when no solve precedes ``t``."""
    mpc = log.robot(robot, "mpc").messages
    solves = [m for m in mpc if float(m["t"]) <= t + 1e-9]
    if not solves:
        return {}
    last = solves[-1]
    tr = tuple(last.get("transition") or ())
    k = len(solves) - 1
    while k > 0 and tuple(solves[k - 1].get("transition") or ()) == tr:
        k -= 1
    first = solves[k]
    t0 = float(first["t"])
    # the successful solve at the start (an infeasible one is followed by the replan's solve at the same t)
    start_ok = next((m for m in solves[k:] if m.get("success") and m.get("states")), None)
    out: dict[str, Any] = {"move": f"{tr[0]}->{tr[1]}" if len(tr) == 2 else None, "move_start_s": t0,
                           "mpc_failures": sum(1 for m in solves[k:] if not m.get("success"))}
    pose = log.robot(robot, "pose_true")
    if not len(pose):
        pose = log.robot(robot, "estimate")
    pt = pose.t
    if len(pt) >= 2:
        j = int(np.clip(np.searchsorted(pt, t0 + 1e-9) - 1, 1, len(pt) - 1))
        xy = pose.stack("x", "y")
        dt = float(pt[j] - pt[j - 1])
        out["plant_speed_m_s"] = float(np.linalg.norm(xy[j] - xy[j - 1]) / dt) if dt > 0 else None
        theta = float(pose["theta"][j])
        if start_ok is not None:
            states = np.asarray(start_ok["states"], dtype=float)[:, :2]
            moved = np.flatnonzero(np.linalg.norm(states - states[0], axis=1) > 1e-3)
            if len(moved):
                d = states[moved[0]] - states[0]
                out["heading_error_rad"] = abs(_wrap(theta - math.atan2(d[1], d[0])))
    if start_ok is not None and len(start_ok.get("state") or ()) == 4:
        vm = np.asarray(start_ok["state"], dtype=float)[2:]
        out["xm_speed_m_s"] = float(np.hypot(*vm))
        if start_ok.get("states"):
            d = np.asarray(start_ok["states"], dtype=float)[-1, :2] - np.asarray(start_ok["state"], dtype=float)[:2]
            nv, nd = float(np.hypot(*vm)), float(np.hypot(*d))
            if nv > 0 and nd > 0:
                out["turn_rad"] = math.acos(max(-1.0, min(1.0, float(vm @ d) / (nv * nd))))
    replans = [float(m["t"]) for m in log.topic("/plan").messages if m.get("event") == "replan"]
    before = [x for x in replans if x <= t0 + 1e-9]
    out["since_replan_s"] = t0 - max(before) if before else None
    out["replan_in_move"] = any(t0 - period - 1e-6 <= x <= t + 1e-9 for x in replans)
    return out


def classify(features: Mapping[str, Any], *, v_min: float, max_turn: float = math.radians(30.0)) -> str:
    """The mechanism class of a contract failure from its :func:`move_features` (module docstring);
    ``max_turn`` [rad] is the run's ``run.handover_max_turn_deg``."""
    if not features:
        return "other"
    if (features.get("mpc_failures") or 0) > 0:
        return "mpc_infeasible"
    if features.get("replan_in_move"):
        return "reinit_after_replan"
    from hiercon_mj.runtime.stack import RobotStack  # x_m faster than its slow speed: a moving hand-over

    xm = features.get("xm_speed_m_s")
    if xm is not None and xm > RobotStack.SLOW_SPEED + 1e-9:
        turn = features.get("turn_rad")
        return "moving_turn" if turn is not None and turn > max_turn else "moving_handover"
    speed = features.get("plant_speed_m_s")
    if speed is not None and speed > v_min:
        return "rolling_start"
    err = features.get("heading_error_rad")
    if err is not None and err > math.pi / 2:
        return "facing_away"
    return "other"


def run_failures(run_dir: str | Path, summary: Mapping[str, Any] | None = None) -> list[Failure]:
    """Every failure of the run in ``run_dir`` with its mechanism (module docstring), first one first.

    Raises:
        FileNotFoundError: the run directory has no ``summary.json`` (and none was given) or no log.
    """
    from hiercon_mj.runtime.log import read_run

    log = read_run(run_dir)
    summary = summary if summary is not None else log.summary
    if summary is None:
        raise FileNotFoundError(f"run directory {str(run_dir)!r} has no summary.json")
    cfg = log.config or {}
    v_min = float((cfg.get("tracking") or {}).get("v_min", 0.01))
    period = float((cfg.get("mpc") or {}).get("period", 1.0))
    max_turn = math.radians(float((cfg.get("run") or {}).get("handover_max_turn_deg", 30.0)))
    robots = log.robots
    out: list[Failure] = []
    verdict = str(summary.get("verdict"))
    if verdict in _VERDICT_CLASS:
        out.append(Failure(verdict, _VERDICT_CLASS[verdict], t_s=(summary.get("metrics") or {}).get("sim_s"),
                           detail=str(summary.get("message") or "")))
    for name, v in failing_contracts(summary):
        t = v.get("first_violation_s")
        shared = shared_cells(log, float(t), robots) if name == "P3" and t is not None else []
        robot = (shared[0] if shared else None) or _violating_robot(log, name, t) or (
            _robot_at_peak(log, name, float(t), robots) if t is not None else None) or (robots[0] if robots else None)
        feats = move_features(log, robot, float(t), period=period) if robot is not None and t is not None else {}
        mechanism = "shared_cell" if shared else classify(feats, v_min=v_min, max_turn=max_turn)
        detail = (f"robots {', '.join(shared)} share a cell; " if shared else "") + str(v.get("detail") or "")
        out.append(Failure(
            name, mechanism, t_s=t, margin=v.get("margin"), robot=robot,
            move=feats.get("move"), move_start_s=feats.get("move_start_s"),
            plant_speed_m_s=feats.get("plant_speed_m_s"), heading_error_rad=feats.get("heading_error_rad"),
            xm_speed_m_s=feats.get("xm_speed_m_s"), since_replan_s=feats.get("since_replan_s"),
            mpc_failures=feats.get("mpc_failures"), detail=detail[:300]))
    if verdict in ("completed", "duration") and summary.get("spec_satisfied") is False:
        off = unplanned_configuration(log, robots)
        if off is not None:
            t_off, cfg, letter = off
            out.append(Failure("spec", "interleaving", t_s=t_off,
                               detail=f"the team passed through {list(cfg)} at t = {t_off:.2f} s, valuation "
                               f"{sorted(letter)}, which no planned configuration has (robots changed cells one "
                               f"after another within a team step); " + str(summary.get("spec_detail") or "")))
        else:
            out.append(Failure("spec", "spec_unsatisfied", detail=str(summary.get("spec_detail") or "")))
    contracts_first = sorted((f for f in out if f.failure not in _VERDICT_CLASS),
                             key=lambda f: (f.t_s is None, f.t_s or 0.0))
    return [f for f in out if f.failure in _VERDICT_CLASS] + contracts_first
