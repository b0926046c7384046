r"""The calibration's noise levels and what each knob of a fit is: fitted, not identifiable, or a prior.

:class:`KnobFit` is the provenance of one knob in a calibration result (``report.md``, the Parquet table,
``preset.toml``'s comment and ``calibration.json`` all show it): ``fitted`` (a value with its 95 %
interval and the test that decided it), ``not identifiable`` from this log (and why; the preset keeps the
base preset's value), or ``prior`` (taken from the named base preset, not looked at in this log).

**The null of every noise test is the fit's own mismatch, not zero.** A noise-free log replayed at the
fitted knobs does not give zero residuals: the fitted gains differ from the truth within their interval,
and the replay is chaotic at contact events (a 1e-5 change of a gain moves a later pose by ~0.1 mm,
:mod:`hiercon_mj.experiments.calibrate`), so every residual statistic has a positive floor — a test
against zero passes on a noise-free log by luck (the nominal demo gave motor noise 0.0029 "kept" and
speed noise 6e-5 m/s). Here the floor is measured: :func:`null_replays` replays the log open-loop,
noise-free, at the four corners of the gains' 95 % interval; each corner is a "noise-free log" whose
mismatch with the fitted replay is what the real log's residual would be with no noise at all. A noise
is reported only when the log's statistic exceeds the largest of the four floors by the statistic's
one-sided 1 − :data:`ALPHA` sampling spread; else it is reported as 0 with a 95 % upper bound.

Estimators (``valid`` samples only; m = :data:`hiercon_mj.sim.RobotKnobs` names):

* ``pose_dropout`` — counted: invalid pose samples / all pose samples of the log, with the exact
  (Clopper–Pearson) 95 % interval. No test: a count is a count.
* ``pose_noise`` / ``pose_heading_noise`` — *successive differences of the pose residual* (observed
  minus the multiple-shooting replay at the fitted knobs), robust scale (1.4826 · MAD) / √2, since white
  pose noise has var(Δr) = 2σ². Bias: upward by the replay's own mismatch (the floor above, subtracted
  as a variance) and by the motor noise's drift between two samples (≈ m·v·Δ, 0.2 mm at m = 0.04,
  v = 0.1 m/s, Δ = 50 ms: 1 % of a 2 mm noise in variance); downward not at all for white noise. Test:
  F = s²(log) / s²(floor) against the F quantile at 1 − α with ν = 0.37 n / 1.5 degrees of freedom
  each (n difference pairs; 0.37 is the MAD's asymptotic efficiency at the normal, 1.5 = 1 + 2ρ² the
  variance inflation of differences of white noise, ρ = −1/2). Interval: the χ²_ν interval of s²,
  minus the floor.
* ``motor_noise`` and ``speed_noise`` — from the measured wheel speeds of an open-loop replay:
  the squared residual e² regressed on the squared replayed speed v², e² = c m² v² + s²; the speed
  loop's filter factor c by a replay with a known motor noise (indirect inference). Slope and intercept
  are each tested against the floors' largest by the segment bootstrap's one-sided 1 − α spread;
  intervals are the bootstrap's 2.5–97.5 % percentiles.
* ``odometry_noise`` — the logged firmware odometry's wheel increments against the fitted replay's,
  regressed likewise (what the motor noise explains subtracted), same floors and bootstrap.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from scipy import stats

__all__ = ["ALPHA", "KnobFit", "dropout_fit", "floor_of", "null_replays", "odometry_noise_fit", "pose_noise_fit",
           "prior", "square_regression", "wheel_noise_fit"]

#: One-sided level of the noise tests.
ALPHA = 0.01
#: Asymptotic efficiency of the MAD scale at the normal (its variance is 1/0.37 that of the SD).
MAD_EFFICIENCY = 0.37
#: Variance inflation of the sample variance of first differences of white noise: 1 + 2ρ², ρ = −1/2.
DIFF_INFLATION = 1.5

FITTED = "fitted"
NOT_IDENTIFIABLE = "not identifiable"
PRIOR = "prior"
STATUSES = (FITTED, NOT_IDENTIFIABLE, PRIOR)


@dataclasses.dataclass(frozen=True)
class KnobFit:
    """What a calibration says about one knob (module docstring).

    ``status``: "fitted", "not identifiable" or "prior"; ``value``: what the preset holds (SI units, see
    ``unit``; ``None``: the MJCF model's value); ``ci95``: the interval that holds the truth — a 95 %
    confidence interval, or for a grid knob (the deadband) the identifiable interval (L_k, L_k+1] — or
    ``None`` (latencies: whole periods, decided by their test); ``method``: how it was estimated;
    ``test``: the test that decided it and its numbers ("" where none applies); ``reason``: why it is not
    fitted, or the prior's source.
    """

    knob: str
    status: str
    value: float | None
    unit: str
    ci95: tuple[float, float] | None = None
    method: str = ""
    test: str = ""
    reason: str = ""

    def __post_init__(self) -> None:
        if self.status not in STATUSES:
            raise ValueError(f"knob {self.knob!r}: status must be one of {STATUSES}, got {self.status!r}")
        if self.status == FITTED and self.ci95 is None and not self.test:
            raise ValueError(f"knob {self.knob!r}: a fitted knob states an interval or a test")
        if self.status != FITTED and not self.reason:
            raise ValueError(f"knob {self.knob!r}: a {self.status} knob states why")

    def summary(self) -> str:
        """One line: status, value, interval, test / reason."""
        unit = "" if self.unit in ("1", "") else f" {self.unit}"
        v = "the model's (MJCF) value" if self.value is None else f"{self.value:.6g}{unit}"
        parts = [self.status, v]
        if self.ci95 is not None:
            parts.append(f"interval [{self.ci95[0]:.4g}, {self.ci95[1]:.4g}]")
        if self.method:
            parts.append(self.method)
        if self.test:
            parts.append(self.test)
        if self.reason:
            parts.append(self.reason)
        return "; ".join(parts)


def prior(knob: str, value: float | None, unit: str, base_name: str, why: str) -> KnobFit:
    """A knob taken from the base preset ``base_name`` (``why``: why this log did not fit it)."""
    return KnobFit(knob, PRIOR, value, unit, reason=f"from the base preset {base_name!r}: {why}")


def dropout_fit(valid: np.ndarray) -> KnobFit:
    """``pose_dropout`` = invalid / all pose samples of the log, Clopper–Pearson 95 % interval."""
    valid = np.asarray(valid, bool)
    n, k = int(valid.size), int(np.sum(~valid))
    if n == 0:
        return KnobFit("pose_dropout", NOT_IDENTIFIABLE, None, "1", reason="no pose samples in the log")
    lo = 0.0 if k == 0 else float(stats.beta.ppf(0.025, k, n - k + 1))
    hi = 1.0 if k == n else float(stats.beta.ppf(0.975, k + 1, n - k))
    return KnobFit("pose_dropout", FITTED, k / n, "1", (lo, hi), method=f"counted: {k} invalid of {n} pose samples",
                   test="exact binomial (Clopper–Pearson) interval")


def null_replays(run: Callable[[tuple[float, float]], Any], gains: Sequence[float],
                 ci95: Sequence[tuple[float, float]]) -> list[Any]:
    """Noise-free replays at the four corners of the gains' 95 % interval (``run(gains)`` replays one)."""
    (l0, l1), (r0, r1) = ci95
    del gains
    return [run((gl, gr)) for gl in (l0, l1) for gr in (r0, r1)]


def _robust_var(x: np.ndarray) -> tuple[float, int]:
    x = x[np.isfinite(x)]
    if len(x) < 3:
        return math.nan, 0
    s = 1.4826 * float(np.median(np.abs(x - np.median(x))))
    return s * s, int(len(x))


def _diff_scatter(obs: np.ndarray, sim: np.ndarray, valid: np.ndarray, seg: np.ndarray) -> tuple[float, float, int]:
    """(var of position residual differences per axis pooled [m²], of heading [rad²], pairs) within segments."""
    from hiercon_mj.drivers.base import wrap_angle

    e_xy = obs[:, :2] - sim[:, :2]
    e_th = wrap_angle(obs[:, 2] - sim[:, 2])
    ok = valid & (seg >= 0)
    pair = ok[1:] & ok[:-1] & (seg[1:] == seg[:-1])
    dxy = np.diff(e_xy, axis=0)[pair]
    dth = np.diff(e_th)[pair]
    vx, n = _robust_var(dxy[:, 0])
    vy, _ = _robust_var(dxy[:, 1])
    vth, _ = _robust_var(dth)
    return 0.5 * (vx + vy), vth, n


def pose_noise_fit(obs: np.ndarray, fitted: np.ndarray, valid: np.ndarray, seg: np.ndarray,
                   floors: Sequence[tuple[float, float]]) -> tuple[KnobFit, KnobFit]:
    """``pose_noise`` and ``pose_heading_noise`` (module docstring) from the log's residual differences
    (``obs`` (M, 3) observed, ``fitted`` (M, 3) the replay at the fit) and the floors: per null replay
    ``(position var, heading var)`` of the same statistic on a noise-free log (:func:`floor_of`)."""
    vxy, vth, n = _diff_scatter(obs, fitted, valid, seg)
    out = []
    for knob, unit, var, k, pooled in (("pose_noise", "m", vxy, 0, 2), ("pose_heading_noise", "rad", vth, 1, 1)):
        floor = max((f[k] for f in floors if math.isfinite(f[k])), default=math.nan)
        if not (n >= 10 and math.isfinite(var)):
            out.append(KnobFit(knob, NOT_IDENTIFIABLE, None, unit,
                               reason=f"too few pairs of successive valid pose samples ({n})"))
            continue
        nu = max(1.0, pooled * MAD_EFFICIENCY * n / DIFF_INFLATION)
        f_q = float(stats.f.ppf(1.0 - ALPHA, nu, nu))
        ratio = var / floor if floor > 0 else (math.inf if var > 0 else 0.0)
        sig = bool(ratio > f_q)
        # white pose noise: var(Δr) = 2σ²
        lo_v = var * nu / float(stats.chi2.ppf(0.975, nu))
        hi_v = var * nu / float(stats.chi2.ppf(0.025, nu))
        fl = floor if math.isfinite(floor) else 0.0
        est = math.sqrt(max(var - fl, 0.0) / 2.0) if sig else 0.0
        lo = math.sqrt(max(lo_v - fl, 0.0) / 2.0) if sig else 0.0
        hi = math.sqrt(max(hi_v, 0.0) / 2.0)
        test = (f"F = s²(log) / s²(noise-free floor) = {ratio:.3g} vs F({nu:.0f}, {nu:.0f}) quantile "
                f"{f_q:.3g} at {1 - ALPHA:g}: " + ("noise resolved" if sig else "not resolved, 0 written"))
        out.append(KnobFit(knob, FITTED, est, unit, (lo, max(hi, est)),
                           method="successive differences of the pose residual (robust scale / √2), "
                                  "the replay's own mismatch subtracted", test=test))
    return out[0], out[1]


def floor_of(null_obs: np.ndarray, null_fit: np.ndarray, valid: np.ndarray, seg: np.ndarray) -> tuple[float, float]:
    """The pose statistic of :func:`pose_noise_fit` on one noise-free log (its replay ``null_fit``)."""
    vxy, vth, _ = _diff_scatter(null_obs, null_fit, valid, seg)
    return vxy, vth


def square_regression(e: np.ndarray, v: np.ndarray) -> tuple[float, float]:
    """Least-squares (slope, intercept) of e² on v² over finite pairs (NaN if fewer than 10)."""
    ok = np.isfinite(e) & np.isfinite(v)
    e, v = e[ok], v[ok]
    if len(e) < 10:
        return math.nan, math.nan
    A = np.column_stack([v**2, np.ones_like(v)])
    coef, *_ = np.linalg.lstsq(A, e**2, rcond=None)
    return float(coef[0]), float(coef[1])


@dataclasses.dataclass(frozen=True)
class WheelNoise:
    """The wheel-speed noise fits: ``motor`` and ``speed`` :class:`KnobFit`, the motor test's numbers
    (``slope``, ``threshold``, ``significant``) for :class:`~hiercon_mj.experiments.calibrate.EffectTest`."""

    motor: KnobFit
    speed: KnobFit
    slope: float
    threshold: float
    significant: bool
    estimate: float


def wheel_noise_fit(e: np.ndarray, v: np.ndarray, null_e: Sequence[np.ndarray], *, c: float,
                    rows: Sequence[np.ndarray], bootstrap: int, rng: np.random.Generator) -> WheelNoise:
    """``motor_noise`` and ``speed_noise`` (module docstring).

    Args:
        e: ``(M, 2)`` measured minus replayed wheel speeds [m/s] (NaN where invalid); v: ``(M, 2)`` the
            replayed speeds [m/s]; null_e: the same residual of each noise-free null replay.
        c: the speed loop's filter factor (slope per motor-noise variance), > 0.
        rows: observation indices per bootstrap block (segment).
    """
    slope, icpt = square_regression(e.ravel(), v.ravel())
    nulls = [square_regression(n.ravel(), v.ravel()) for n in null_e]
    n_slope = max((s for s, _ in nulls if math.isfinite(s)), default=0.0)
    n_icpt = max((i for _, i in nulls if math.isfinite(i)), default=0.0)
    boot = []
    for _ in range(bootstrap):
        pick = np.concatenate([rows[i] for i in rng.integers(0, len(rows), size=len(rows))])
        b = square_regression(e[pick].ravel(), v[pick].ravel())
        if all(math.isfinite(x) for x in b):
            boot.append(b)
    arr = np.asarray(boot) if len(boot) >= 10 else np.full((1, 2), math.nan)
    dev = arr - arr.mean(axis=0)
    spread = np.quantile(dev, 1.0 - ALPHA, axis=0) if len(boot) >= 10 else np.array([math.inf, math.inf])
    lo_q = np.quantile(arr, 0.025, axis=0) if len(boot) >= 10 else np.array([math.nan, math.nan])
    hi_q = np.quantile(arr, 0.975, axis=0) if len(boot) >= 10 else np.array([math.nan, math.nan])

    def one(knob: str, unit: str, stat: float, floor: float, sp: float, lo: float, hi: float,
            scale: Callable[[float], float], what: str) -> tuple[KnobFit, bool, float]:
        thr = floor + sp
        sig = bool(math.isfinite(stat) and math.isfinite(thr) and stat > thr)
        est = scale(stat - floor) if sig else 0.0
        lo_v = scale(lo - floor) if (sig and math.isfinite(lo)) else 0.0
        hi_v = scale(hi) if math.isfinite(hi) else math.inf
        test = (f"{what} {stat:.3g} vs the noise-free floor {floor:.3g} + its bootstrap {1 - ALPHA:g} spread "
                f"{sp:.3g} = {thr:.3g}: " + ("noise resolved" if sig else "not resolved, 0 written"))
        return KnobFit(knob, FITTED, est, unit, (lo_v, max(hi_v, est)), method="indirect inference on the "
                       "measured wheel speeds (e² on v², segment bootstrap)", test=test), sig, thr

    def motor_scale(x: float) -> float:
        return math.sqrt(max(x, 0.0) / c)

    def speed_scale(x: float) -> float:
        return math.sqrt(max(x, 0.0))

    motor, sig_m, thr_m = one("motor_noise", "1", slope, n_slope, float(spread[0]), float(lo_q[0]),
                              float(hi_q[0]), motor_scale, "slope of e² on v²")
    speed, _, _ = one("speed_noise", "m/s", icpt, n_icpt, float(spread[1]), float(lo_q[1]), float(hi_q[1]),
                      speed_scale, "intercept of e² on v² [m²/s²]")
    return WheelNoise(motor, speed, float(slope), float(thr_m), sig_m, motor_scale(slope - n_slope))


def odometry_noise_fit(d_log: np.ndarray, d_sim: np.ndarray, null_d: Sequence[np.ndarray], *, mult: int,
                       motor_slope: float, rows: Sequence[np.ndarray], bootstrap: int,
                       rng: np.random.Generator, motor_slope_hi: float | None = None) -> KnobFit:
    """``odometry_noise`` (module docstring): ``d_*`` ``(M, 2)`` wheel increments [m] of the log, of the
    fitted replay and of each null replay; ``mult`` driver samples per logged sample; ``motor_slope`` what
    the fitted motor noise adds to the slope; ``motor_slope_hi`` what a motor noise at its 95 % upper bound
    adds (the interval's lower end subtracts it: with the motor noise unresolved, the odometry scatter may
    be partly motor noise, and the point value, motor share 0, is then an upper estimate)."""
    scale_v = d_sim / math.sqrt(mult)
    slope, _ = square_regression((d_log - d_sim).ravel(), scale_v.ravel())
    if not math.isfinite(slope):
        return KnobFit("odometry_noise", NOT_IDENTIFIABLE, None, "1", reason="too few odometry increments")
    floor = max((s for s, _ in (square_regression((n - d_sim).ravel(), scale_v.ravel()) for n in null_d)
                 if math.isfinite(s)), default=0.0) + max(motor_slope, 0.0)
    boot = []
    for _ in range(bootstrap):
        pick = np.concatenate([rows[i] for i in rng.integers(0, len(rows), size=len(rows))])
        b, _ = square_regression((d_log[pick] - d_sim[pick]).ravel(), scale_v[pick].ravel())
        if math.isfinite(b):
            boot.append(b)
    if len(boot) >= 10:
        arr = np.asarray(boot)
        sp = float(np.quantile(arr - arr.mean(), 1.0 - ALPHA))
        lo, hi = float(np.quantile(arr, 0.025)), float(np.quantile(arr, 0.975))
    else:
        sp, lo, hi = math.inf, math.nan, math.nan
    thr = floor + sp
    sig = bool(slope > thr)
    est = math.sqrt(max(slope - floor, 0.0)) if sig else 0.0
    floor_hi = floor - max(motor_slope, 0.0) + max(motor_slope if motor_slope_hi is None else motor_slope_hi, 0.0)
    lo_v = math.sqrt(max(lo - floor_hi, 0.0)) if (sig and math.isfinite(lo)) else 0.0
    hi_v = math.sqrt(max(hi, 0.0)) if math.isfinite(hi) else math.inf
    test = (f"slope {slope:.3g} vs the noise-free floor (+ the motor noise's share) {floor:.3g} + its bootstrap "
            f"{1 - ALPHA:g} spread {sp:.3g} = {thr:.3g}: " + ("noise resolved" if sig else "not resolved, 0 written")
            + ("" if motor_slope_hi is None else "; the interval's lower end allows a motor noise up to its upper "
               "bound (the value assumes none: an upper estimate)"))
    return KnobFit("odometry_noise", FITTED, est, "1", (lo_v, max(hi_v, est)),
                   method="logged odometry increments vs the fitted replay's (segment bootstrap)", test=test)
