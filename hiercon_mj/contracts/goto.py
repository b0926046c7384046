r"""P1.hw: what the hardware fallback (go-to-point P-controller, thesis ch. 8) guarantees, and its monitor.

The thesis's P1 (the plant within δ of the linear interpolation of x_m) is a promise of the feedback-
linearization tracker; the go-to-point controller never made it, and on hardware it is broken by tens of
millimetres (thesis ch. 8, and every shipped lab scenario here). What the go-to-point controller *does*
promise follows from its law (:mod:`hiercon_mj.tracking.goto`): during period k its target is fixed, the
prediction's position ``k_a`` periods ahead, g_k = x_m((k + k_a)T); unsaturated and facing the target
(v = k_v d cos φ with φ → 0), the distance to it decays as ``ḋ = -k_v d``, by ``e^{-k_v T}`` per period.

Derivation (Euclidean distances). Let D_k = |p(kT) − g_{k−1}| (the distance to the previous target at the
boundary) and Δ̄ = max_k |x_m((k+1)T) − x_m(kT)| (the largest mid-level step). The target moves by at most
Δ̄ per period, so ``D_{k+1} ≤ (D_k + Δ̄) e^{-k_v T}``, whose fixed point bounds every D_k that starts below it:
``D_k ≤ Δ̄ / (e^{k_v T} − 1)``. The previous target is (k_a − 1) steps ahead of x_m(kT), so at every period
boundary::

    |p(kT) − x_m(kT)| ≤ ε_hw = Δ̄ (k_a − 1 + 1 / (e^{k_v T} − 1)) + δ

where the last δ is the allowance for what the derivation leaves out — the turn-in-place phases (v = 0
while |φ| exceeds the rotate threshold), the cos φ < 1 factor, the v_max cap and the plant's own dynamics;
it is stated here and not tuned per run. Between boundaries the robot drives towards targets inside the
convex (p_i ∪ p_j) ⊖ B_δ, so the tube part of the promise is P3's (the plant stays in its commanded cells;
P3's margin is its depth there).

For thesis_ch7's lab variant (T = 0.5 s, k_v = 2 s⁻¹, k_a = 1) the lag factor is 1/(e − 1) = 0.58: a robot
following 84 mm mid-level steps lags at most 49 mm + δ at the boundaries.
"""

from __future__ import annotations

import math

import numpy as np

from hiercon_mj.contracts.monitors import Verdict


def lag_bound(step_max: float, *, period: float, lookahead: int, k_v: float, delta: float) -> float:
    """ε_hw [m] for the largest mid-level step ``step_max`` [m] (see the module docstring).

    Raises:
        ValueError: non-positive period, k_v or delta, lookahead < 1, or a negative step.
    """
    if not (period > 0 and k_v > 0 and delta > 0):
        raise ValueError(f"`period`, `k_v` and `delta` must be positive, got {period!r}, {k_v!r}, {delta!r}")
    if lookahead < 1:
        raise ValueError(f"`lookahead` must be at least 1, got {lookahead!r}")
    if not step_max >= 0:
        raise ValueError(f"`step_max` must be a non-negative distance, got {step_max!r}")
    return float(step_max) * (lookahead - 1 + 1.0 / math.expm1(k_v * period)) + float(delta)


def check_goto(plant_t: np.ndarray, plant_xy: np.ndarray, mid_t: np.ndarray, mid_xy: np.ndarray,
               mid_piece: np.ndarray | None = None, *, period: float, lookahead: int, k_v: float, delta: float,
               sample_tol: float = 1e-6, name: str = "P1.hw") -> Verdict:
    """P1.hw over one robot: at every mid-level sample t = kT, ``|p(kT) − x_m(kT)|₂ ≤ ε_hw``.

    Args:
        plant_t, plant_xy: plant samples ``(n,)``, ``(n, 2)`` [s, m].
        mid_t, mid_xy, mid_piece: mid-level samples ``(K,)``, ``(K, 2)`` and their piece ids (a replan's
            re-initialisation starts a new piece; Δ̄ is taken within pieces).
        period, lookahead, k_v, delta: T [s], k_a, the go-to-point gain [1/s], δ [m].
        sample_tol: a plant sample within this many seconds of kT counts as the sample at kT.
    """
    pt = np.asarray(plant_t, dtype=float)
    pxy = np.asarray(plant_xy, dtype=float).reshape(-1, 2)
    mt = np.asarray(mid_t, dtype=float)
    mxy = np.asarray(mid_xy, dtype=float).reshape(-1, 2)
    piece = np.zeros(len(mt), dtype=int) if mid_piece is None else np.asarray(mid_piece)
    steps = [float(np.linalg.norm(mxy[k + 1] - mxy[k])) for k in range(len(mt) - 1) if piece[k + 1] == piece[k]]
    step_max = max(steps, default=0.0)
    eps = lag_bound(step_max, period=period, lookahead=lookahead, k_v=k_v, delta=delta)
    errs: list[tuple[float, float]] = []
    for k, tk in enumerate(mt):
        i = int(np.searchsorted(pt, tk))
        for j in (i, i - 1):
            if 0 <= j < len(pt) and abs(pt[j] - tk) <= sample_tol:
                errs.append((float(tk), float(np.linalg.norm(pxy[j] - mxy[k]))))
                break
    if not errs:
        return Verdict(name, "bottom", True, None, None, samples=0, detail="no mid-level sample to judge")
    worst_t, worst = max(errs, key=lambda e: e[1])
    bad = [t for t, e in errs if e > eps]
    detail = (f"max |p(kT) - x_m(kT)| = {worst * 1e3:.1f} mm at t = {worst_t:.2f} s; bound eps_hw = "
              f"{eps * 1e3:.1f} mm (largest mid-level step {step_max * 1e3:.1f} mm, k_a = {lookahead}, "
              f"k_v T = {k_v * period:.2f}, + delta {delta * 1e3:.0f} mm)")
    return Verdict(name, "bottom", not bad, eps - worst, min(bad) if bad else None, samples=len(errs),
                   detail=detail, extra={"epsilon_hw": eps, "max_boundary_error": worst, "max_step": step_max})
