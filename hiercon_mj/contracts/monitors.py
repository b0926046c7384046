"""Contract monitors: pure functions over recorded signals that give each guarantee a verdict.

Thesis section 5-2-4 / 5-4 (the maps are in :mod:`hiercon_mj.contracts.signals`):

* **P1** (bottom layer): ``y_1c ∈ S⁻¹_{(ε,δ)-T} ∘ S_T(y_1c)`` — the plant position stays within δ (L∞) of
  the *linear* periodic interpolation of the mid-level samples, and within ε of each sample at t = kT.
  Margin [m] = min(δ − max deviation, ε − max sample deviation).
* **P2** (middle layer): ``y_2c ∈ Q⁻¹ ∘ E_N⁻¹ ∘ E ∘ Q(y_2c)`` — per commanded transition (p_i, p_j), the
  realised mid-level positions, quantized and eventified, are exactly ``p_i p_j`` (or ``p_i`` for a stay),
  the target is reached (position in p_j ⊖ B_δ) within N periods, and every position lies in
  (p_i ∪ p_j) ⊖ B_δ. Margin [m] = min over positions of (L∞ depth in p_i ∪ p_j) − δ; the step margin
  (N − periods used) is in the detail. An infeasible MPC is a violation at its time.
* **P3** (top layer): ``S_3 ∥ Π_3 ⊨ φ`` — every plan's lasso satisfies φ (checked by the independent
  evaluator :func:`hiercon_mj.spec.evaluate`, passed in as results), and the realised cell word is
  consistent with the plan: at every sample the plant is in the commanded cells p_i ∪ p_j, the word of
  each command is a prefix of ``p_i p_j``, and (teams) no two robots share a cell. Margin [m] = min L∞
  depth of the plant in the commanded cells (how close it came to an uncommanded cell).

Assumptions each layer makes of the one below (and of the plant), each with the layer that provides it:

* ``A1.reference`` (bottom assumes, middle provides): the reference speed |ṗ_d| ≤ the plant's speed limit.
* ``A1.actuation`` (bottom assumes, plant provides: S_1 is the unconstrained unicycle): the commanded
  (v, ω) needs no wheel saturation, |v| + |ω| L / 2 ≤ wheel limit.
* ``A1.start`` (bottom assumes, top provides: it decides when a move starts): when a move first reaches the
  middle layer the plant is in the tracker's certified start set — the Lyapunov level-set bound within
  r = δ − c α T dv_max, and at rest when x_m is (:mod:`hiercon_mj.tracking.start` states and proves it);
  margin [m] per move, :func:`check_start`.
* ``A1.handover`` (bottom assumes, top provides): a move that begins while x_m still moves (no start for the
  tracker: the reference stays C³ through the knot) turns at most ``run.handover_max_turn_deg`` from x_m's
  velocity; a sharper turn is taken from rest. Margin [rad] per moving hand-over, :func:`check_start`.
* ``A2.transitions`` (middle assumes, top provides): every commanded transition passed the N-step
  reachability check (or is a stay).
* ``A2.start`` (middle assumes, itself and the runtime provide): the mid-level state is in C_pi when a
  command arrives (checked in :mod:`hiercon_mj.runtime.summary` with the sets' invariant).

Blame (:func:`blame`): the violated verdict with the earliest first violation; its ``layer`` is the layer
whose guarantee broke first (for an assumption, the layer that provides it). Ties go to the lower layer.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Literal

import numpy as np

from hiercon_mj.contracts.geometry import union_depth
from hiercon_mj.contracts.signals import eventify, linear_interpolate, quantize
from hiercon_mj.planning.workspace import Workspace

Layer = Literal["plant", "bottom", "middle", "top", "runtime"]
LAYER_ORDER: dict[str, int] = {"plant": 0, "bottom": 1, "middle": 2, "top": 3, "runtime": 4}


@dataclasses.dataclass(frozen=True)
class Verdict:
    """One contract's (or assumption's) verdict over a run.

    Attributes:
        name: ``"P1"``, ``"P2"``, ``"P3"``, ``"A1.reference"``, ...
        layer: the layer whose guarantee this is (for an assumption: the layer that provides it).
        holds: no violation in the checked signal (vacuously true when ``samples == 0``).
        margin: worst margin in ``unit`` (> 0 holds with room; < 0 violated by that much); ``None`` for
            a discrete check.
        first_violation_s: driver time [s] of the first violation, or ``None``.
        unit: unit of ``margin``.
        samples: how many samples/episodes were checked.
        detail: human-readable explanation (what broke, where).
    """

    name: str
    layer: str
    holds: bool
    margin: float | None
    first_violation_s: float | None
    unit: str = "m"
    samples: int = 0
    detail: str = ""
    extra: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        m = self.margin
        return {
            "holds": self.holds,
            "margin": None if m is None or not math.isfinite(m) else float(m),
            "first_violation_s": self.first_violation_s,
            "layer": self.layer,
            "unit": self.unit,
            "samples": self.samples,
            "detail": self.detail,
            **{k: v for k, v in self.extra.items()},
        }


def combine(name: str, verdicts: Sequence[Verdict], *, layer: str | None = None) -> Verdict:
    """One verdict from per-robot verdicts: holds = all, margin = min, first violation = earliest.

    Numeric ``extra`` entries are merged: ``max_*`` by max, ``violations`` by sum, others by min.
    """
    if not verdicts:
        return Verdict(name, layer or "runtime", True, None, None, samples=0, detail="nothing to check")
    margins = [v.margin for v in verdicts if v.margin is not None]
    firsts = [v.first_violation_s for v in verdicts if v.first_violation_s is not None]
    details = [v.detail for v in verdicts if not v.holds] or [v.detail for v in verdicts]
    extra: dict[str, Any] = {}
    for v in verdicts:
        for k, x in v.extra.items():
            if not isinstance(x, int | float) or x is None:
                continue
            if k not in extra:
                extra[k] = x
            elif k.startswith("max_"):
                extra[k] = max(extra[k], x)
            elif k == "violations":
                extra[k] += x
            else:
                extra[k] = min(extra[k], x)
    return Verdict(
        name=name,
        layer=layer or verdicts[0].layer,
        holds=all(v.holds for v in verdicts),
        margin=min(margins) if margins else None,
        first_violation_s=min(firsts) if firsts else None,
        unit=verdicts[0].unit,
        samples=sum(v.samples for v in verdicts),
        detail="; ".join(d for d in details if d),
        extra=extra,
    )


def first_word_break(symbols: Sequence[str | None], expected: Sequence[str]) -> int | None:
    """Index of the first symbol at which ``eventify(symbols[:i+1])`` stops being a prefix of ``expected``."""
    seen: list[str | None] = []
    for i, s in enumerate(symbols):
        if not seen or s != seen[-1]:
            seen.append(s)
            if len(seen) > len(expected) or seen[-1] != expected[len(seen) - 1]:
                return i
    return None


# -- P1 ----------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class P1Result:
    """P1 verdict plus the deviation signal ``(n,)`` [m] (NaN where no mid-level segment covers t)."""

    verdict: Verdict
    deviation: np.ndarray


def check_p1(
    plant_t: np.ndarray,
    plant_xy: np.ndarray,
    mid_t: np.ndarray,
    mid_xy: np.ndarray,
    mid_piece: np.ndarray | None = None,
    *,
    delta: float,
    epsilon: float | None = None,
    sample_tol: float = 1e-6,
    name: str = "P1",
) -> P1Result:
    """P1 over one robot: plant ``(n, 2)`` at ``plant_t`` vs the linear interpolation of ``mid_xy`` ``(K, 2)``.

    ``mid_piece`` ``(K,)`` splits the mid-level samples into independently interpolated pieces (a
    re-initialisation after a replan starts a new piece); a plant sample covered by several pieces is
    judged against the latest one. ``epsilon`` defaults to ``delta``. Samples at t = kT (within
    ``sample_tol`` s) are also checked against ε.
    """
    if not delta > 0:
        raise ValueError(f"`delta` must be positive, got {delta!r}")
    eps = delta if epsilon is None else float(epsilon)
    pt = np.asarray(plant_t, dtype=float)
    pxy = np.asarray(plant_xy, dtype=float).reshape(-1, 2)
    mt = np.asarray(mid_t, dtype=float)
    mxy = np.asarray(mid_xy, dtype=float).reshape(-1, 2)
    piece = np.zeros(len(mt), dtype=int) if mid_piece is None else np.asarray(mid_piece)
    ref = np.full_like(pxy, np.nan)
    sample_dev: list[tuple[float, float]] = []
    for pid in dict.fromkeys(piece.tolist()):
        sel = piece == pid
        ts, xs = mt[sel], mxy[sel]
        r = linear_interpolate(ts, xs, pt)
        ok = ~np.isnan(r[:, 0])
        ref[ok] = r[ok]
        idx = np.searchsorted(pt, ts)
        for k, i in enumerate(idx):
            for j in (i - 1, i):
                if 0 <= j < len(pt) and abs(pt[j] - ts[k]) <= sample_tol:
                    sample_dev.append((float(pt[j]), float(np.max(np.abs(pxy[j] - xs[k])))))
                    break
    dev = np.max(np.abs(pxy - ref), axis=1)
    covered = ~np.isnan(dev)
    n = int(covered.sum())
    if n == 0 and not sample_dev:
        return P1Result(Verdict(name, "bottom", True, None, None, samples=0, detail="no mid-level segment"), dev)
    max_dev = float(np.nanmax(dev)) if n else 0.0
    max_sdev = max((d for _, d in sample_dev), default=0.0)
    margin = min(delta - max_dev, eps - max_sdev)
    viol_t = list(pt[covered][dev[covered] > delta]) + [t for t, d in sample_dev if d > eps]
    first = float(min(viol_t)) if viol_t else None
    holds = first is None
    i_max = int(np.nanargmax(dev)) if n else 0
    detail = (
        f"max |p - T_T(x_m)|_inf = {max_dev * 1e3:.3f} mm (delta {delta * 1e3:.3g} mm) at t = {pt[i_max]:.2f} s; "
        f"max sample deviation {max_sdev * 1e3:.3f} mm (epsilon {eps * 1e3:.3g} mm)"
    )
    verdict = Verdict(
        name, "bottom", holds, margin, first, samples=n, detail=detail,
        extra={"max_deviation": max_dev, "max_sample_deviation": max_sdev},
    )
    return P1Result(verdict, dev)


# -- P2 ----------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class TransitionEpisode:
    """The mid-level trajectory realised under one command (p_i → p_j) of one robot.

    Attributes:
        robot, source, target: who, and the commanded transition (source == target: a stay).
        t: ``(K,)`` period times [s]; ``t[0]`` = when the command arrived.
        states: ``(K, 4)`` realised mid-level states (px, py, vx, vy) at ``t``.
        end: "completed" (the team moved on), "open" (the run ended), "aborted" (a replan replaced it).
        failures: ``(t, reason)`` of each infeasible MPC solve during the episode.
    """

    robot: str
    source: str
    target: str
    t: np.ndarray
    states: np.ndarray
    end: Literal["completed", "open", "aborted"] = "completed"
    failures: tuple[tuple[float, str], ...] = ()


def check_p2(
    episodes: Sequence[TransitionEpisode],
    workspace: Workspace,
    *,
    delta: float,
    horizon: int,
    in_target_invariant: Callable[[str, np.ndarray], bool] | None = None,
    name: str = "P2",
) -> Verdict:
    """P2 over transition episodes (see the module docstring).

    ``in_target_invariant(cell, state (4,))`` decides arrival when given (the state is in C_pj); otherwise
    arrival is position in p_j ⊖ B_δ.
    """
    margin = math.inf
    step_margin = math.inf
    viol: list[tuple[float, str]] = []
    checked = 0
    for ep in episodes:
        states = np.asarray(ep.states, dtype=float).reshape(-1, 4)
        if len(states) == 0:
            continue
        checked += 1
        cells = [workspace.cell(ep.source)] if ep.source == ep.target else [
            workspace.cell(ep.source), workspace.cell(ep.target)]
        depth = union_depth(states[:, :2], cells) - delta
        margin = min(margin, float(depth.min()))
        bad = np.flatnonzero(depth < -1e-9)
        if len(bad):
            k = int(bad[0])
            viol.append((float(ep.t[k]), f"{ep.robot} {ep.source}->{ep.target}: mid-level left "
                         f"({ep.source} ∪ {ep.target}) ⊖ B_δ by {-depth[k] * 1e3:.2f} mm at t = {ep.t[k]:.2f} s"))
        tgt = [workspace.cell(ep.target)]
        in_tgt = union_depth(states[:, :2], tgt) >= delta - 1e-9
        if in_target_invariant is not None:
            in_tgt = in_tgt & np.array([in_target_invariant(ep.target, s) for s in states])
        arrived = np.flatnonzero(in_tgt)
        if len(arrived):
            step_margin = min(step_margin, horizon - int(arrived[0]))
            if arrived[0] > horizon:
                k = int(arrived[0])
                viol.append((float(ep.t[horizon]), f"{ep.robot} {ep.source}->{ep.target}: reached the target "
                             f"after {k} > N = {horizon} periods"))
        elif len(states) - 1 >= horizon:
            viol.append((float(ep.t[horizon]), f"{ep.robot} {ep.source}->{ep.target}: not in the target after "
                         f"N = {horizon} periods"))
        syms = quantize(states[:, :2], workspace)
        expected = [ep.source] if ep.source == ep.target else [ep.source, ep.target]
        k_break = first_word_break(syms, expected)
        if k_break is not None:
            viol.append((float(ep.t[k_break]), f"{ep.robot}: mid-level word {eventify(syms)} is not the "
                         f"commanded transition {expected}"))
        for t_fail, reason in ep.failures:
            viol.append((float(t_fail), f"{ep.robot} {ep.source}->{ep.target}: MPC infeasible at "
                         f"t = {t_fail:.2f} s ({reason})"))
    if checked == 0:
        return Verdict(name, "middle", True, None, None, samples=0, detail="no transition episodes")
    viol.sort()
    first = viol[0][0] if viol else None
    detail = (f"{checked} transitions; min depth in (p_i ∪ p_j) ⊖ B_δ = {margin * 1e3:.2f} mm; "
              f"min step margin N - k_arrival = {step_margin if math.isfinite(step_margin) else 'n/a'}")
    if viol:
        detail = viol[0][1] + f" ({len(viol)} violation(s)); " + detail
    return Verdict(name, "middle", not viol, margin, first, samples=checked, detail=detail,
                   extra={"step_margin": step_margin if math.isfinite(step_margin) else None,
                          "violations": len(viol)})


# -- P3 ----------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Command:
    """One command the top layer gave one robot: move ``source`` → ``target`` from time ``t`` [s] on."""

    t: float
    source: str
    target: str


def allowed_depth(
    t: np.ndarray, xy: np.ndarray, commands: Sequence[Command], workspace: Workspace
) -> tuple[np.ndarray, np.ndarray]:
    """``(n,)`` L∞ depth of each sample in its commanded cells, and ``(n,)`` command index (-1: none yet)."""
    t = np.asarray(t, dtype=float)
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    depth = np.full(len(t), np.nan)
    cmd_idx = np.full(len(t), -1, dtype=int)
    starts = np.array([c.t for c in commands], dtype=float)
    for k, c in enumerate(commands):
        end = starts[k + 1] if k + 1 < len(commands) else np.inf
        sel = (t >= c.t - 1e-9) & (t < end - 1e-9)
        if not sel.any():
            continue
        cells = [workspace.cell(c.source)] if c.source == c.target else [
            workspace.cell(c.source), workspace.cell(c.target)]
        depth[sel] = union_depth(xy[sel], cells)
        cmd_idx[sel] = k
    return depth, cmd_idx


def check_p3(
    tracks: Mapping[str, tuple[np.ndarray, np.ndarray]],
    commands: Mapping[str, Sequence[Command]],
    workspace: Workspace,
    *,
    plan_checks: Sequence[tuple[float, bool, str]] = (),
    exclusive_cells: bool = False,
    name: str = "P3",
) -> Verdict:
    """P3 over a team.

    Args:
        tracks: robot → (t ``(n,)``, plant positions ``(n, 2)``); all robots sampled at the same times
            when ``exclusive_cells`` is set.
        commands: robot → its commands in time order.
        plan_checks: ``(t, satisfied, formula)`` per plan used (the independent evaluator's answer).
        exclusive_cells: also require that no two robots are in one cell at a sample.
    """
    viol: list[tuple[float, str]] = []
    margin = math.inf
    samples = 0
    for t_plan, ok, what in plan_checks:
        if not ok:
            viol.append((float(t_plan), f"the plan made at t = {t_plan:.2f} s does not satisfy {what}"))
    cells_of: dict[str, list[str | None]] = {}
    for robot, (t, xy) in tracks.items():
        cmds = list(commands.get(robot, ()))
        depth, idx = allowed_depth(t, xy, cmds, workspace)
        ok = idx >= 0
        samples += int(ok.sum())
        if ok.any():
            margin = min(margin, float(np.nanmin(depth[ok])))
            bad = np.flatnonzero(ok & (depth < 0))
            if len(bad):
                k = int(bad[0])
                c = cmds[idx[k]]
                viol.append((float(t[k]), f"{robot} left its commanded cells {c.source}->{c.target} at "
                             f"t = {t[k]:.2f} s (by {-depth[k] * 1e3:.1f} mm)"))
        syms = quantize(xy, workspace)
        cells_of[robot] = syms
        for k, c in enumerate(cmds):
            sel = np.flatnonzero(idx == k)
            if len(sel) == 0:
                continue
            expected = [c.source] if c.source == c.target else [c.source, c.target]
            sub = [syms[i] for i in sel]
            k_break = first_word_break(sub, expected)
            if k_break is not None:
                viol.append((float(t[sel[k_break]]), f"{robot}: realised word {eventify(sub)} under command "
                             f"{c.source}->{c.target} (expected a prefix of {expected})"))
    if exclusive_cells and len(tracks) > 1:
        robots = list(tracks)
        n = min(len(cells_of[r]) for r in robots)
        t0 = tracks[robots[0]][0]
        for i in range(n):
            here = [cells_of[r][i] for r in robots if cells_of[r][i] is not None]
            if len(set(here)) < len(here):
                dup = sorted({c for c in here if here.count(c) > 1})
                viol.append((float(t0[i]), f"two robots share cell {dup[0]} at t = {t0[i]:.2f} s"))
                break
    viol.sort()
    first = viol[0][0] if viol else None
    m = margin if math.isfinite(margin) else None
    detail = f"min depth in the commanded cells = {m * 1e3:.1f} mm" if m is not None else "no samples"
    if plan_checks:
        detail += f"; {sum(ok for _, ok, _ in plan_checks)}/{len(plan_checks)} plans satisfy φ (evaluator)"
    if viol:
        detail = viol[0][1] + f" ({len(viol)} violation(s)); " + detail
    return Verdict(name, "top", not viol, m, first, samples=samples, detail=detail,
                   extra={"violations": len(viol)})


# -- assumptions -------------------------------------------------------------------------------------


def check_bound(
    name: str,
    layer: str,
    t: np.ndarray,
    value: np.ndarray,
    limit: float,
    *,
    unit: str,
    what: str,
    tol: float = 1e-9,
) -> Verdict:
    """A generic ``value(t) <= limit`` assumption: margin = limit − max value, first time it exceeds."""
    t = np.asarray(t, dtype=float)
    v = np.asarray(value, dtype=float)
    ok = ~np.isnan(v)
    if not ok.any():
        return Verdict(name, layer, True, None, None, unit=unit, samples=0, detail=f"no {what} samples")
    vmax = float(v[ok].max())
    bad = np.flatnonzero(ok & (v > limit + tol))
    first = float(t[bad[0]]) if len(bad) else None
    detail = f"max {what} = {vmax:.4g} {unit} (limit {limit:.4g} {unit})"
    if len(bad):
        detail += f", exceeded in {len(bad)}/{int(ok.sum())} samples from t = {first:.2f} s"
    return Verdict(name, layer, not len(bad), limit - vmax, first, unit=unit, samples=int(ok.sum()), detail=detail)


def check_start(
    samples: Sequence[Any],
    margin: Callable[[Any], float],
    *,
    name: str = "A1.start",
    layer: str = "top",
    what: str = "",
    unit: str = "m",
) -> Verdict:
    """``A1.start`` (or ``A1.handover``) over the move starts of a run: ``margin(sample)`` ≥ 0 at every one.

    ``samples``: objects with ``t``, ``robot``, ``transition``, ``speed`` [m/s] (a
    :class:`~hiercon_mj.tracking.start.StartSample`); ``margin``: the condition's margin function, in
    ``unit`` (``"m"`` for A1.start, ``"rad"`` for A1.handover's turn).
    """
    if not samples:
        return Verdict(name, layer, True, None, None, samples=0, unit=unit, detail="no move started")
    ms = [(float(margin(x)), x) for x in samples]
    bad = [(m, x) for m, x in ms if m < 0]
    worst_m, worst = min(ms, key=lambda p: p[0])
    first = min((float(x.t) for _, x in bad), default=None)
    shown = f"{math.degrees(worst_m):+.1f} deg" if unit == "rad" else f"{1e3 * worst_m:+.2f} mm"
    detail = (f"worst start: {worst.robot} {worst.transition[0]}->{worst.transition[1]} at t = {float(worst.t):.2f} s, "
              f"margin {shown} (plant {1e3 * float(worst.speed):.1f} mm/s)")
    if bad:
        detail = f"{len(bad)}/{len(ms)} moves started outside the start set; " + detail
    if what:
        detail += f"; {what}"
    return Verdict(name, layer, not bad, worst_m, first, unit=unit, samples=len(ms), detail=detail,
                   extra={"violations": len(bad), "max_start_speed": max(float(x.speed) for x in samples)})


def check_transitions(
    commands: Mapping[str, Sequence[Command]],
    allowed: Callable[[str, str], bool],
    *,
    name: str = "A2.transitions",
) -> Verdict:
    """Every commanded move (source ≠ target) is a transition the middle layer can perform (``allowed``)."""
    bad: list[tuple[float, str]] = []
    n = 0
    for robot, cmds in commands.items():
        for c in cmds:
            if c.source == c.target:
                continue
            n += 1
            if not allowed(c.source, c.target):
                bad.append((c.t, f"{robot}: {c.source}->{c.target} at t = {c.t:.2f} s fails the N-step check"))
    bad.sort()
    return Verdict(name, "top", not bad, None, bad[0][0] if bad else None, unit="", samples=n,
                   detail=bad[0][1] if bad else f"{n} commanded moves, all pass the N-step reachability check")


def blame(verdicts: Sequence[Verdict]) -> Verdict | None:
    """The violated verdict that broke first (ties: the lower layer), or ``None`` if all hold."""
    broken = [v for v in verdicts if not v.holds and v.first_violation_s is not None]
    if not broken:
        broken_no_t = [v for v in verdicts if not v.holds]
        return min(broken_no_t, key=lambda v: LAYER_ORDER.get(v.layer, 9)) if broken_no_t else None
    return min(broken, key=lambda v: (v.first_violation_s, LAYER_ORDER.get(v.layer, 9)))
