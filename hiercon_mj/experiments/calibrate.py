r"""Fitting the simulator's sim-to-real knobs to a recorded run, without overclaiming.

What is fitted, and how (one robot; :class:`~hiercon_mj.sim.RobotKnobs` names):

* ``wheel_gain`` (left, right) — by ``scipy.optimize.least_squares`` on the pose residuals of a
  multiple-shooting replay (:mod:`hiercon_mj.experiments.replay`): observed (x, y, θ·s) minus the
  replay's, s = ``heading_scale`` [m/rad]. From poses alone a wheel's motor gain and its radius scale
  are indistinguishable (both scale the rim speed, and the firmware's measured speed sees neither), so
  the fit gives the *effective* rim-speed factor gain × radius_scale and writes it as ``wheel_gain``
  with ``radius_scale`` = 1.
  **The gain fit** (``least_squares``, trust-region reflective) uses a central-difference Jacobian over
  ±1 % of each gain (:data:`FIT_JAC`, :data:`FIT_DIFF_STEP`), also for the covariance below. The replay is
  a smooth function of the gains only on that scale: on small scales the contact dynamics around hard
  reversals and starts from rest switch one way or the other (measured: a 1e-5 change of a gain moved the
  heading by 0.16 mrad at a reversal and a later pose by ~0.1 mm, 50 × its smooth effect), so the sum of
  squares is rough. A forward difference over 1e-3 takes such jumps for slope; its Gauss–Newton steps are
  rejected, the trust region shrinks and the fit stops on ``xtol`` far from the optimum (on the known-knob
  runs: errors of 0.003–0.07 with the truth's sum of squares lower than the fit's, so outside the stated
  intervals in 8 of 38; which runs fail moved with the MuJoCo build). Over ±1 % the jumps are a few per cent
  of the slope, and a noise-free log is fitted to 1e-4.
* ``command_latency`` and ``pose_latency`` — the pose fit sees only their sum, the *total delay* (both
  delay the observed motion), found on a grid over whole command periods (the radio sends on its ticks,
  so finer latencies are not identifiable). The measured wheel speeds are not delayed by the pose source,
  so a second profile (wheel-speed residuals of an open-loop replay: the wheel speeds do not depend on
  where the robot is) gives the command latency; the pose latency is the rest, in whole observation
  periods.
* ``deadband`` — a grid over the quantized command levels the log actually contains: the cost is
  piecewise constant in the deadband (commands are whole 5 mm/s radio steps), so only the interval
  between two present levels is identifiable; the interval is reported and its midpoint written.
* noise levels: ``pose_noise`` / ``pose_heading_noise`` from the first differences of the pose residual
  (white pose noise has var(Δr) = 2σ²); ``pose_dropout`` = the invalid fraction; ``motor_noise`` and
  ``speed_noise`` from the measured wheel speeds: the residual variance is regressed on the squared
  set-point, var = c·m²·v² + s², with the speed loop's filtering factor c found by simulation (a replay
  with a known motor noise) — indirect inference; ``odometry_noise`` likewise from the logged firmware
  odometry increments (their residual against a noise-free replay, minus what the fitted motor noise
  explains, regressed on the squared increment).

**Model selection** (an absent effect is reported as 0, not as the best grid point): the total delay,
the command latency and the deadband are each kept only when a likelihood-ratio test rejects the
effect's absence: LR = (SSE₀ − SSE₁) / (σ̂² τ) > χ²₁ quantile at 1 − α/m (α = :data:`ALPHA`, m grid
candidates, Bonferroni), where σ̂² is the residual variance at the alternative and τ the residuals'
integrated autocorrelation time (the replay's residuals are correlated in time; τ = 1 is the textbook
white-noise LR). The motor noise is kept when the regression slope is above zero by more than the
one-sided 1 − α quantile of its segment-bootstrap distribution.

**Uncertainty of the gains**: the cluster-robust (sandwich) covariance with the multiple-shooting
segments as clusters, (JᵀJ)⁻¹ (Σₖ JₖᵀrₖrₖᵀJₖ) (JᵀJ)⁻¹ · K/(K − 1), or — when larger, as it can be
with few segments, whose cluster estimate is noisy — the Gauss–Newton variance times the residuals'
autocorrelation time τ; and a 95 % interval g ± t₀.₉₇₅,K−1 · se. The segments are nearly
independent (each re-anchors on the observed pose), the residuals within a segment are not (a
motor-noise drift accumulates), which the plain Gauss–Newton covariance s²(JᵀJ)⁻¹ ignores (it is
reported too, as a lower bound). Coverage is validated on seeded synthetic runs with known knobs
(tests/test_calibrate_coverage.py).

**Refusals** (:class:`~hiercon_mj.errors.ConfigError` with the reason): a log of the ideal driver
(nothing physical to fit), too short a log (fewer than two segments), too little excitation (under
:data:`MIN_MOVING_S` of commanded motion), a log that does not determine the gains (a 95 % interval
wider than ±:data:`MAX_GAIN_HALF_WIDTH`: too short, too noisy or too little excitation).

Not fitted, and said so in the notes: ``wheel_speed_max`` (the top wheel speed is only seen when the
commands reach it; it is kept from the base preset, with the largest commanded speed named) and
``odometry_wheel_base`` (kept from the base).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats
from scipy.optimize import least_squares

from hiercon_mj.errors import ConfigError
from hiercon_mj.experiments.replay import ReplayData, Replayer, pose_residuals

#: Family-wise level of the model-selection tests.
ALPHA = 0.01
#: Least commanded motion a log must hold [s] (either wheel at >= 10 mm/s).
MIN_MOVING_S = 2.0
#: Widest acceptable 95 % half-width of a wheel gain [-]: wider means the log does not excite the gains.
MAX_GAIN_HALF_WIDTH = 0.05
#: Finite-difference Jacobian of the gain fit: central differences over ±:data:`FIT_DIFF_STEP` (relative).
#: The replay is not smooth in the gains on small scales (module docstring, "the gain fit"): a forward
#: difference at 1e-3 took contact-event jumps for slope and stopped the fit up to 0.06 from the optimum.
FIT_JAC = "3-point"
#: Relative step of :data:`FIT_JAC` [-]: ±1 % of a gain, where the residuals are close to linear in it.
FIT_DIFF_STEP = 1e-2


@dataclasses.dataclass
class EffectTest:
    """Model selection for one effect whose absence is the null (see the module docstring).

    ``best``: the best grid value; ``selected``: what is written (``best`` when significant, else 0);
    ``statistic`` and ``threshold``: the test's (LR or slope / bootstrap quantile); ``tau``: the
    autocorrelation time used (1 where not applicable).
    """

    name: str
    best: float
    selected: float
    statistic: float
    threshold: float
    significant: bool
    tau: float = 1.0


@dataclasses.dataclass
class CalibrationResult:
    """The fit (see the module docstring). Lengths in m, times in s, speeds in m/s.

    ``knobs`` is the fitted :class:`~hiercon_mj.sim.RobotKnobs` (what :func:`write_preset` saves).
    ``wheel_gain_std``: cluster-robust standard error; ``wheel_gain_ci95``: the 95 % interval per wheel;
    ``wheel_gain_std_jacobian``: the plain Gauss–Newton one (a lower bound); ``tests``: model selection
    per effect. ``rms_nominal`` / ``rms_fit``: pose residual RMS [m] (x, y, θ·heading_scale pooled) of the
    multiple-shooting replay with the base knobs and with the fit.
    """

    robot: str
    knobs: Any
    wheel_gain: tuple[float, float]
    wheel_gain_std: tuple[float, float]
    wheel_gain_ci95: tuple[tuple[float, float], tuple[float, float]]
    wheel_gain_std_jacobian: tuple[float, float]
    command_latency: float
    pose_latency: float
    total_delay: float
    latency_profile: dict[float, float]
    speed_latency_profile: dict[float, float]
    deadband: float
    deadband_interval: tuple[float, float]
    deadband_profile: dict[float, float]
    pose_noise: float
    pose_heading_noise: float
    pose_dropout: float
    motor_noise: float
    speed_noise: float
    odometry_noise: float | None
    rms_nominal: float
    rms_fit: float
    segments: int
    samples: int
    replays: int
    wall_s: float
    tests: dict[str, EffectTest]
    notes: list[str]

    def to_json(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        from hiercon_mj.config import to_mapping

        d["knobs"] = to_mapping(self.knobs)
        for key in ("latency_profile", "speed_latency_profile", "deadband_profile"):
            d[key] = {f"{k:g}": v for k, v in getattr(self, key).items()}
        return d


class _Problem:
    """Residual function of the gains for one (latency, deadband), with caching of the last replay."""

    def __init__(self, data: ReplayData, replayer: Replayer, base: Any, heading_scale: float) -> None:
        self.data = data
        self.rep = replayer
        self.base = base
        self.hs = heading_scale
        seg_of = replayer.segment_of()
        starts = [a for a, _ in replayer.segs]
        r0 = pose_residuals(data, _zero_result(data), heading_scale=heading_scale, skip_first=starts)
        self.mask = np.isfinite(r0) & (seg_of >= 0)[:, None]
        self.row_segment = np.broadcast_to(seg_of[:, None], r0.shape)[self.mask]
        self.last: Any = None

    def knobs(self, gains: np.ndarray, latency: float, deadband: float) -> Any:
        return self.base.replace(wheel_gain=(float(gains[0]), float(gains[1])), radius_scale=(1.0, 1.0),
                                 command_latency=float(latency), deadband=float(deadband), motor_noise=0.0,
                                 pose_noise=0.0, pose_heading_noise=0.0, pose_dropout=0.0, pose_latency=0.0,
                                 odometry_noise=0.0, speed_noise=0.0)

    def residual(self, gains: np.ndarray, latency: float, deadband: float) -> np.ndarray:
        res = self.rep.run(self.knobs(gains, latency, deadband))
        self.last = res
        r = pose_residuals(self.data, res, heading_scale=self.hs, skip_first=[a for a, _ in self.rep.segs])
        out = r[self.mask]
        return np.where(np.isfinite(out), out, 0.0)

    def matrix(self, r: np.ndarray) -> np.ndarray:
        """``(M, 3)`` residuals from the masked vector ``r`` (NaN where masked out)."""
        out = np.full(self.mask.shape, np.nan)
        out[self.mask] = r
        return out


def _zero_result(data: ReplayData) -> Any:
    from hiercon_mj.experiments.replay import ReplayResult

    M = len(data.t_obs)
    return ReplayResult(np.zeros((M, 3)), np.zeros((M, 2)))


def deadband_candidates(data: ReplayData, deadband_max: float) -> list[tuple[float, tuple[float, float]]]:
    """``(deadband value, identifiable interval)`` per distinguishable deadband up to ``deadband_max``.

    The first is 0 (nothing zeroed; any deadband up to the lowest present level acts the same); each
    further one zeroes every quantized level of the log up to a present level L_k and keeps L_{k+1}: any
    deadband in (L_k, L_{k+1}] acts the same; the value is the interval's midpoint.
    """
    from hiercon_mj.sim import quantize_speed

    levels = np.unique(np.round(np.abs(quantize_speed(data.cmd)).ravel(), 9))
    levels = levels[levels > 0]
    out: list[tuple[float, tuple[float, float]]] = [(0.0, (0.0, float(levels[0]) if len(levels) else math.inf))]
    for k in range(len(levels)):
        if levels[k] > deadband_max:
            break
        hi = float(levels[k + 1]) if k + 1 < len(levels) else math.inf
        value = 0.5 * (levels[k] + hi) if math.isfinite(hi) else float(levels[k]) + 0.0025
        out.append((float(value), (float(levels[k]), hi)))
    return out


def autocorrelation_time(r: np.ndarray, segment_of: np.ndarray, *, max_lag: int = 200) -> float:
    """Integrated autocorrelation time τ = 1 + 2 Σ ρ_L of residuals ``r (M, c)`` within segments.

    ρ_L is pooled over the columns and the segments (``segment_of (M,)``, -1 = outside; NaN rows are
    skipped pairwise), not demeaned (a drift within a segment counts as correlation); the sum stops at
    the first ρ_L below 0.05 (initial positive sequence). τ >= 1.
    """
    r = np.asarray(r, float).reshape(len(segment_of), -1)
    seg = np.asarray(segment_of)
    ok = np.isfinite(r) & (seg >= 0)[:, None]
    x = np.where(ok, r, 0.0)
    denom = float(np.sum(x * x))
    if denom <= 0:
        return 1.0
    tau = 1.0
    for lag in range(1, min(max_lag, len(seg) - 1) + 1):
        pair = (seg[lag:] == seg[:-lag]) & (seg[lag:] >= 0)
        num = float(np.sum((x[lag:] * x[:-lag])[pair]))
        rho = num / denom
        if rho < 0.05:
            break
        tau += 2.0 * rho
    return max(1.0, tau)


def lr_test(name: str, sse_null: float, sse_alt: float, *, sigma2: float, tau: float, candidates: int,
            best: float) -> EffectTest:
    """The likelihood-ratio test of an effect against its absence (module docstring); SSEs in m²."""
    m = max(1, int(candidates))
    threshold = float(stats.chi2.ppf(1.0 - ALPHA / m, 1))
    lr = (sse_null - sse_alt) / (sigma2 * tau) if sigma2 > 0 else (math.inf if sse_null > sse_alt else 0.0)
    sig = bool(lr > threshold and best != 0.0)
    return EffectTest(name, float(best), float(best) if sig else 0.0, float(lr), threshold, sig, float(tau))


def _check_log(data: ReplayData) -> None:
    """Refuse logs that cannot be calibrated (module docstring), naming the reason."""
    driver = str(data.run.info.get("driver") or "")
    if "ideal" in driver.lower():
        raise ConfigError(f"run {str(data.run.path)!r} was made with the ideal driver ({driver}): it has no "
                          "physics to calibrate (its knobs are exact unicycles); calibrate a MuJoCo or lab run")
    moving = np.any(np.abs(data.cmd) >= 0.01, axis=1)
    if len(data.t_cmd) > 1:
        dt = np.diff(np.append(data.t_cmd, data.duration))
        moving_s = float(np.sum(dt[moving]))
    else:
        moving_s = 0.0
    if moving_s < MIN_MOVING_S:
        raise ConfigError(f"too little excitation to calibrate robot {data.robot!r}: {moving_s:.1f} s of "
                          f"commanded motion (|wheel command| >= 10 mm/s) in the log, need >= {MIN_MOVING_S:g} s")
    if int(np.sum(data.valid)) < 20:
        raise ConfigError(f"too few valid pose samples to calibrate robot {data.robot!r}: {int(np.sum(data.valid))}")


def calibrate(
    data: ReplayData,
    *,
    base: Any = None,
    latency_max: float = 0.06,
    deadband_max: float = 0.04,
    segment_s: float = 2.0,
    heading_scale: float = 0.05,
    bootstrap: int = 200,
    seed: int = 0,
    noise: bool = True,
    progress: Callable[[float, str], None] | None = None,
) -> CalibrationResult:
    """Fit wheel gains, command latency, deadband and noise levels to one robot's recorded run.

    Args:
        data: from :func:`hiercon_mj.experiments.replay.load_replay_data`.
        base: the knobs the fit starts from and keeps for what it does not fit (top speeds, odometry
            wheel base); default ``preset("nominal")``.
        latency_max: largest total delay of the grid [s] (the grid step is the command period).
        deadband_max: largest deadband considered [m/s].
        segment_s: multiple-shooting segment length [s].
        heading_scale: weight of the heading residual [m/rad].
        bootstrap: segment-bootstrap resamples of the motor-noise test (>= 20 when ``noise``).
        seed: seeds the bootstrap and the indirect-inference replays.
        noise: estimate the noise levels (else they are copied from ``base``).
        progress: called as ``progress(fraction, stage)`` when a fit stage starts (``fraction`` of the
            calibration's work done, in [0, 1], weighted by each stage's typical share of the replays;
            ``stage`` names what runs now) and with ``(1.0, "done")`` at the end.

    Raises:
        ConfigError: a log that cannot be calibrated (ideal driver, too short, too little excitation;
            the message says which), bad options.
    """
    from hiercon_mj.sim import preset

    t0 = time.perf_counter()
    base = base if base is not None else preset("nominal")
    for name, v in (("latency_max", latency_max), ("deadband_max", deadband_max)):
        if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
            raise ConfigError(f"`{name}` must be a finite number >= 0, got {v!r}")
    if not (isinstance(bootstrap, int) and bootstrap >= 0):
        raise ConfigError(f"`bootstrap` must be an integer >= 0, got {bootstrap!r}")
    if noise and bootstrap < 20:
        raise ConfigError(f"`bootstrap` must be >= 20 to test the motor noise, got {bootstrap!r}")
    _check_log(data)
    rep = Replayer(data, segment_s=segment_s)
    if len(rep.segs) < 2:
        rep.close()
        raise ConfigError(f"the log of robot {data.robot!r} is too short to calibrate: "
                          f"{data.duration:.2f} s gives {len(rep.segs)} segment(s) of {segment_s:g} s (need >= 2)")
    open_loop = Replayer(data, segment_s=math.inf)
    try:
        return _calibrate(data, rep, open_loop, base=base, latency_max=latency_max, deadband_max=deadband_max,
                          heading_scale=heading_scale, bootstrap=bootstrap, seed=seed, noise=noise, t0=t0,
                          stage=_Stages(progress, noise=noise))
    finally:
        rep.close()
        open_loop.close()


#: The fit stages of :func:`calibrate`, in order, with their typical share of its wall time (measured on a
#: 20 s synthetic log and the 20 s manoeuvre: the first gain fit 15–30 %, one or two delay/deadband rounds
#: 40–55 %, model selection 4 %, the speed-based command latency 6–20 %, the noise levels 4 %).
STAGE_WEIGHTS: dict[str, float] = {"gains": 0.25, "delay/deadband": 0.5, "model selection": 0.05,
                                   "command latency": 0.15, "noise levels": 0.05}


class _Stages:
    """Reports :func:`calibrate`'s progress: ``stage(name, within)`` = stage ``name`` starts (or is
    ``within`` ∈ [0, 1) done); the fraction passed on is the weight of the stages before it plus ``within``
    of its own, normalised over the stages that run (no noise levels when ``noise`` is off)."""

    def __init__(self, progress: Callable[[float, str], None] | None, *, noise: bool) -> None:
        self.progress = progress
        self.weights = {k: w for k, w in STAGE_WEIGHTS.items() if noise or k != "noise levels"}
        self.total = sum(self.weights.values())

    def __call__(self, name: str, within: float = 0.0) -> None:
        if self.progress is None:
            return
        if name == "done":
            self.progress(1.0, "done")
            return
        before = 0.0
        for k, w in self.weights.items():
            if k == name:
                break
            before += w
        self.progress(min(1.0, (before + within * self.weights[name]) / self.total), name)


def _segment_sse(prob: _Problem, r: np.ndarray, nseg: int) -> np.ndarray:
    return np.bincount(prob.row_segment, weights=r * r, minlength=nseg)


def _calibrate(data: ReplayData, rep: Replayer, open_loop: Replayer, *, base: Any, latency_max: float,
               deadband_max: float, heading_scale: float, bootstrap: int, seed: int, noise: bool,
               t0: float, stage: _Stages) -> CalibrationResult:
    prob = _Problem(data, rep, base, heading_scale)
    cp = float(data.sim.command_period)
    n_lat = int(math.floor(latency_max / cp + 1e-9))
    latencies = [round(k * cp, 12) for k in range(n_lat + 1)]
    dbs = deadband_candidates(data, deadband_max)
    notes: list[str] = []
    seg_of = rep.segment_of()

    def fit(lat: float, db: float, x0: np.ndarray) -> Any:
        return least_squares(prob.residual, x0, args=(lat, db), bounds=([0.3, 0.3], [2.0, 2.0]),
                             jac=FIT_JAC, diff_step=FIT_DIFF_STEP, xtol=1e-6, ftol=1e-8, max_nfev=30)

    def sse(gains: np.ndarray, lat: float, db: float) -> float:
        r = prob.residual(gains, lat, db)
        return float(r @ r)

    stage("gains")
    x = np.array(base.wheel_gain, float)
    r_nom = prob.residual(x, float(base.command_latency), float(base.deadband))
    rms_nominal = float(np.sqrt(np.mean(r_nom**2)))
    # Coordinate descent: gains by least squares at the current (delay, deadband); then each grid's profile
    # at the current gains (one replay per grid point); repeat until both grid choices are stable.
    lat_best, db_best = 0.0, 0.0
    best = fit(lat_best, db_best, x)
    x = best.x
    lat_profile: dict[float, float] = {}
    db_profile: dict[float, float] = {}
    n_grid = len(latencies) + len(dbs)
    for k in range(4):
        # progress: round k spans [1 − 2^−k, 1 − 2^−(k+1)) of the stage (most logs settle in one or two
        # rounds); within it a grid replay counts one and the gain fit about as much as the whole grid
        def within(j: int, k: int = k) -> None:
            stage("delay/deadband", 1.0 - 0.5**k + 0.5 ** (k + 1) * j / (2 * n_grid))

        lat_profile, db_profile = {}, {}
        for lat in latencies:
            within(len(lat_profile))
            lat_profile[lat] = sse(x, lat, db_best)
        new_lat = min(lat_profile, key=lat_profile.get)
        for db, _ in dbs:
            within(len(latencies) + len(db_profile))
            db_profile[db] = sse(x, new_lat, db)
        new_db = min(db_profile, key=db_profile.get)
        within(n_grid)
        best = fit(new_lat, new_db, x)
        x = best.x
        changed = (new_lat, new_db) != (lat_best, db_best)
        lat_best, db_best = new_lat, new_db
        if not changed:
            break
    else:
        notes.append("delay/deadband coordinate descent did not settle in 4 rounds")

    # Model selection: each effect against its absence, at the other's selected value.
    stage("model selection")
    r_alt = prob.residual(x, lat_best, db_best)
    n = len(r_alt)
    sigma2 = float(r_alt @ r_alt) / max(1, n - 2)
    tau = autocorrelation_time(prob.matrix(r_alt), seg_of)
    sse_alt = float(r_alt @ r_alt)
    t_delay = lr_test("total_delay", sse(x, 0.0, db_best), sse_alt, sigma2=sigma2, tau=tau,
                      candidates=len(latencies) - 1, best=lat_best)
    t_db = lr_test("deadband", sse(x, lat_best, 0.0), sse_alt, sigma2=sigma2, tau=tau, candidates=len(dbs) - 1,
                   best=db_best)
    lat_sel, db_sel = t_delay.selected, t_db.selected
    if (lat_sel, db_sel) != (lat_best, db_best):
        best = fit(lat_sel, db_sel, x)
    gains = best.x
    r = prob.residual(gains, lat_sel, db_sel)
    fit_result = prob.last
    rms_fit = float(np.sqrt(np.mean(r**2)))
    db_interval = next(iv for v, iv in dbs if v == db_sel)
    if len(dbs) == 1:
        notes.append("no quantized command level below deadband_max: the deadband is not identifiable")

    # Command latency from the measured wheel speeds of an open-loop replay (they do not depend on the
    # pose, so no re-anchoring is needed and nothing of the anchoring leaks in).
    stage("command latency")
    total_delay = lat_sel
    speed_profile: dict[float, float] = {}
    cmd_lat, pose_lat = total_delay, 0.0
    tests = {"total_delay": t_delay, "deadband": t_db}
    valid_speeds = np.all(np.isfinite(data.speeds), axis=1)
    if valid_speeds.sum() >= 10:
        spd_res: dict[float, np.ndarray] = {}
        for j, lat in enumerate(latencies):
            stage("command latency", j / len(latencies))
            sim = open_loop.run(prob.knobs(gains, lat, db_sel), speeds=True)
            e = (data.speeds - sim.speeds)
            e[~valid_speeds] = np.nan
            spd_res[lat] = e
            speed_profile[lat] = float(np.nansum(e**2))
        lat_s = min(speed_profile, key=speed_profile.get)
        e_alt = spd_res[lat_s]
        ne = int(np.isfinite(e_alt).sum())
        seg1 = np.where(valid_speeds, 0, -1)
        t_cmd = lr_test("command_latency", speed_profile[0.0], speed_profile[lat_s],
                        sigma2=speed_profile[lat_s] / max(1, ne - 1), tau=autocorrelation_time(e_alt, seg1),
                        candidates=len(latencies) - 1, best=lat_s)
        tests["command_latency"] = t_cmd
        cmd_lat = t_cmd.selected
        if cmd_lat > total_delay + 1e-9:
            notes.append(f"wheel speeds say command latency {cmd_lat * 1e3:.0f} ms > the poses' total delay "
                         f"{total_delay * 1e3:.0f} ms; command latency set to the total delay, pose latency 0")
            cmd_lat = total_delay
        obs_dt = float(data.sim.observation_period)
        pose_lat = max(0.0, round((total_delay - cmd_lat) / obs_dt) * obs_dt)
    else:
        notes.append("no measured wheel speeds: the total delay is written as command latency (pose latency 0)")

    # Gains: cluster-robust covariance (segments as clusters) and the plain Gauss-Newton one.
    J = np.asarray(best.jac, float)
    m, p = J.shape
    nseg = len(rep.segs)
    s2 = float(r @ r) / max(1, m - p)
    JTJ = J.T @ J
    rowseg = prob.row_segment
    try:
        inv = np.linalg.inv(JTJ)
        std_j = np.sqrt(np.clip(np.diag(s2 * inv), 0.0, None))
        meat = np.zeros((p, p))
        for k in range(nseg):
            sk = J[rowseg == k].T @ r[rowseg == k]
            meat += np.outer(sk, sk)
        cov = inv @ meat @ inv * nseg / max(1, nseg - 1)
        # With few segments the cluster estimate is itself noisy (it can come out small by chance); the
        # Gauss-Newton one scaled by the residuals' autocorrelation time is a second, independent estimate
        # of the same variance: the larger of the two is used.
        tau_fit = autocorrelation_time(prob.matrix(r), seg_of)
        std = np.maximum(np.sqrt(np.clip(np.diag(cov), 0.0, None)), std_j * math.sqrt(tau_fit))
    except np.linalg.LinAlgError:
        std_j = std = np.full(2, math.inf)
    tq = float(stats.t.ppf(0.975, max(1, nseg - 1)))
    ci = tuple((float(g - tq * s), float(g + tq * s)) for g, s in zip(gains, std, strict=True))
    half = float(np.max(tq * std)) if np.all(np.isfinite(std)) else math.inf
    if not half <= MAX_GAIN_HALF_WIDTH:
        raise ConfigError(f"the log does not determine the wheel gains of robot {data.robot!r}: the 95 % interval "
                          f"of a gain is ±{half:.3f} (> ±{MAX_GAIN_HALF_WIDTH:g}); too short or too noisy a log, or "
                          "too little excitation (drive straight and turn both ways)")

    # noise levels
    odo: float | None = None
    if noise:
        stage("noise levels")
        pn, hn = _pose_noise(data, fit_result, rep)
        dropout = float(1.0 - np.mean(data.valid))
        mn, sn, t_mn = _wheel_noise(data, open_loop, prob, gains, cmd_lat, db_sel, seed=seed, notes=notes,
                                    segments=seg_of, bootstrap=bootstrap)
        if t_mn is not None:
            tests["motor_noise"] = t_mn
        odo = _odometry_noise(data, open_loop, prob, gains, cmd_lat, db_sel, mn, seed=seed, notes=notes)
        if odo is not None and t_mn is not None and not t_mn.significant:
            notes.append(f"odometry noise {odo:.3f} is an upper bound: with the motor noise unresolved (written as "
                         "0) its share of the odometry increments' scatter is not subtracted")
    else:
        pn, hn, dropout, mn, sn = (base.pose_noise, base.pose_heading_noise, base.pose_dropout, base.motor_noise,
                                   base.speed_noise)
    _top_speed_note(data, open_loop, base, gains, notes)
    stage("done")
    knobs = prob.knobs(gains, cmd_lat, db_sel).replace(
        pose_noise=pn, pose_heading_noise=hn, pose_dropout=min(dropout, 0.999), motor_noise=min(mn, 0.49),
        speed_noise=sn, odometry_noise=base.odometry_noise if odo is None else odo, pose_latency=pose_lat)
    return CalibrationResult(
        robot=data.robot, knobs=knobs, wheel_gain=(float(gains[0]), float(gains[1])),
        wheel_gain_std=(float(std[0]), float(std[1])), wheel_gain_ci95=(ci[0], ci[1]),
        wheel_gain_std_jacobian=(float(std_j[0]), float(std_j[1])),
        command_latency=float(cmd_lat), pose_latency=float(pose_lat), total_delay=float(total_delay),
        latency_profile=lat_profile, speed_latency_profile=speed_profile, deadband=float(db_sel),
        deadband_interval=(float(db_interval[0]), float(db_interval[1])), deadband_profile=db_profile,
        pose_noise=float(pn), pose_heading_noise=float(hn), pose_dropout=float(dropout), motor_noise=float(mn),
        speed_noise=float(sn), odometry_noise=odo, rms_nominal=rms_nominal, rms_fit=rms_fit, segments=nseg,
        samples=int(m), replays=rep.n_evals + open_loop.n_evals, wall_s=time.perf_counter() - t0, tests=tests,
        notes=notes)


def _top_speed_note(data: ReplayData, open_loop: Replayer, base: Any, gains: np.ndarray, notes: list[str]) -> None:
    """Say why the top wheel speed is not fitted (it is kept from ``base``)."""
    drv = open_loop._driver
    vmax = float(np.max(np.abs(data.cmd))) if len(data.cmd) else 0.0
    kept = ("the model's" if base.wheel_speed_max is None else
            f"{base.wheel_speed_max[0]:.1f} / {base.wheel_speed_max[1]:.1f} rad/s")
    if drv is None:
        notes.append(f"top wheel speed not fitted (kept: {kept})")
        return
    rim = drv.wheel_speed_max(data.robot)  # top rim speeds (left, right) [m/s] of the base's knobs
    reach = min(float(r) / max(float(g), 1e-9) for r, g in zip(rim, gains, strict=True))
    if vmax < reach:
        notes.append(f"top wheel speed not fitted (kept: {kept}): the largest command, {vmax * 1e3:.0f} mm/s, is "
                     f"below the {reach * 1e3:.0f} mm/s where a wheel saturates, so the log does not show it")
    else:
        notes.append(f"top wheel speed not fitted (kept: {kept}) although the commands reach {vmax * 1e3:.0f} mm/s, "
                     f"above the {reach * 1e3:.0f} mm/s where a wheel saturates: check the fit's residuals there")


def _robust_std(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    if len(x) < 3:
        return math.nan
    return float(1.4826 * np.median(np.abs(x - np.median(x))))


def _pose_noise(data: ReplayData, sim: Any, rep: Replayer) -> tuple[float, float]:
    """(position std per axis [m], heading std [rad]) from first differences of the pose residual."""
    from hiercon_mj.drivers.base import wrap_angle

    e_xy = data.obs[:, :2] - sim.pose[:, :2]
    e_th = wrap_angle(data.obs[:, 2] - sim.pose[:, 2])
    seg = rep.segment_of()
    ok = data.valid & (seg >= 0)
    pair = ok[1:] & ok[:-1] & (seg[1:] == seg[:-1])
    dxy = np.diff(e_xy, axis=0)[pair]
    dth = np.diff(e_th)[pair]
    sx = np.nanmean([_robust_std(dxy[:, 0]), _robust_std(dxy[:, 1])]) / math.sqrt(2.0)
    sth = _robust_std(dth) / math.sqrt(2.0)
    return float(sx), float(sth)


def _moments(e: np.ndarray, v: np.ndarray) -> tuple[float, float]:
    """Least-squares (slope, intercept) of e² on v² over finite pairs (NaN if fewer than 10)."""
    ok = np.isfinite(e) & np.isfinite(v)
    e, v = e[ok], v[ok]
    if len(e) < 10:
        return math.nan, math.nan
    A = np.column_stack([v**2, np.ones_like(v)])
    coef, *_ = np.linalg.lstsq(A, e**2, rcond=None)
    return float(coef[0]), float(coef[1])


def _wheel_noise(data: ReplayData, open_loop: Replayer, prob: _Problem, gains: np.ndarray, lat: float, db: float,
                 *, seed: int, notes: list[str], segments: np.ndarray,
                 bootstrap: int) -> tuple[float, float, EffectTest | None]:
    """(motor_noise, speed_noise, the motor-noise test) by indirect inference on the measured wheel speeds.

    The slope of e² on v² (e = measured − simulated speed, v = simulated) is tested against 0 with a
    segment bootstrap (blocks = the multiple-shooting segments: residuals within one are correlated): the
    motor noise is kept when the slope exceeds the bootstrap's one-sided 1 − α spread.
    """
    if not np.isfinite(data.speeds).any():
        notes.append("no measured wheel speeds: motor and speed noise not estimated (0)")
        return 0.0, 0.0, None
    clean = open_loop.run(prob.knobs(gains, lat, db), speeds=True)
    valid = np.all(np.isfinite(data.speeds), axis=1)
    e = np.where(valid[:, None], data.speeds - clean.speeds, np.nan)
    slope, icpt = _moments(e.ravel(), clean.speeds.ravel())
    m0 = 0.05
    noisy = open_loop.run(prob.knobs(gains, lat, db).replace(motor_noise=m0), seed=seed + 1, speeds=True)
    slope0, _ = _moments(np.where(valid[:, None], noisy.speeds - clean.speeds, np.nan).ravel(), clean.speeds.ravel())
    c = slope0 / m0**2 if slope0 > 0 else math.nan
    speed = math.sqrt(max(icpt, 0.0)) if math.isfinite(icpt) else 0.0
    if not (math.isfinite(c) and c > 0):
        notes.append("the speed loop filters the motor noise out of the measured speeds: motor noise not estimated")
        return 0.0, float(speed), None
    rng = np.random.default_rng(seed)
    ids = [k for k in np.unique(segments) if k >= 0]
    rows = [np.flatnonzero(segments == k) for k in ids]
    boot = []
    for _ in range(bootstrap):
        pick = np.concatenate([rows[i] for i in rng.integers(0, len(rows), size=len(rows))])
        b, _ = _moments(e[pick].ravel(), clean.speeds[pick].ravel())
        if math.isfinite(b):
            boot.append(b)
    spread = float(np.quantile(np.asarray(boot) - np.mean(boot), 1.0 - ALPHA)) if len(boot) >= 10 else math.inf
    mn = math.sqrt(max(slope, 0.0) / c)
    sig = bool(math.isfinite(slope) and slope > spread and spread >= 0)
    test = EffectTest("motor_noise", float(mn), float(mn) if sig else 0.0, float(slope), float(spread), sig)
    if not sig:
        bound = math.sqrt(max(slope + spread, 0.0) / c) if math.isfinite(spread) else math.nan
        notes.append(f"motor noise not resolved against the speed noise: < {bound:.3f} at level {1 - ALPHA:g}; "
                     "written as 0")
    return test.selected, float(speed), test


def _odometry_increments(odom: np.ndarray, wheel_base: float) -> np.ndarray:
    """``(M, 2)`` wheel increments (left, right) [m] between consecutive odometry poses ``(M, 3)`` (row 0 NaN)."""
    from hiercon_mj.drivers.base import wrap_angle

    out = np.full((len(odom), 2), np.nan)
    if len(odom) < 2:
        return out
    dth = wrap_angle(np.diff(odom[:, 2]))
    mid = odom[:-1, 2] + 0.5 * dth
    dc = np.diff(odom[:, 0]) * np.cos(mid) + np.diff(odom[:, 1]) * np.sin(mid)
    out[1:, 0] = dc - 0.5 * wheel_base * dth
    out[1:, 1] = dc + 0.5 * wheel_base * dth
    return out


def _odometry_noise(data: ReplayData, open_loop: Replayer, prob: _Problem, gains: np.ndarray, lat: float,
                    db: float, motor_noise: float, *, seed: int, notes: list[str]) -> float | None:
    """Relative odometry noise per driver sample, or None (with a note) when the log has no odometry.

    The logged odometry's wheel increments minus a noise-free replay's: their variance is
    σ²·Σ(sub-sample increments²) + what the motor noise adds (measured by a replay with the fitted motor
    noise, subtracted); a logged increment over m driver samples of equal size has Σ = d²/m.
    """
    odom = data.odometry
    if odom is None or not np.isfinite(odom).any():
        notes.append("no odometry in the log: odometry noise not fitted (kept from the base)")
        return None
    wb = float(data.run.info.get("wheel_base") or 0.041)
    clean = open_loop.run(prob.knobs(gains, lat, db), speeds=True)
    if clean.odometry is None:
        notes.append("the replay gives no odometry: odometry noise not fitted (kept from the base)")
        return None
    d_log = _odometry_increments(odom, wb)
    d_sim = _odometry_increments(clean.odometry, wb)
    mult = max(1, int(round(float(np.median(np.diff(data.t_obs))) / float(data.sim.observation_period))))
    slope_log, _ = _moments((d_log - d_sim).ravel(), d_sim.ravel() / math.sqrt(mult))
    slope_motor = 0.0
    if motor_noise > 0:
        noisy = open_loop.run(prob.knobs(gains, lat, db).replace(motor_noise=motor_noise), seed=seed + 2,
                              speeds=True)
        if noisy.odometry is not None:
            d_noisy = _odometry_increments(noisy.odometry, wb)
            slope_motor, _ = _moments((d_noisy - d_sim).ravel(), d_sim.ravel() / math.sqrt(mult))
    if not math.isfinite(slope_log):
        notes.append("too few odometry increments: odometry noise not fitted (kept from the base)")
        return None
    return float(math.sqrt(max(slope_log - (slope_motor if math.isfinite(slope_motor) else 0.0), 0.0)))


def _effect_row(t: EffectTest | None, unit: str, scale: float) -> str:
    if t is None:
        return "not tested"
    verdict = "kept" if t.significant else "absent (written as 0)"
    if t.name == "motor_noise":
        return (f"estimate {t.best:.4f}: {verdict}; slope of e² on v² {t.statistic:.3g} vs its bootstrap "
                f"{1 - ALPHA:g} spread {t.threshold:.3g}")
    return (f"best grid value {t.best * scale:.3g} {unit}: {verdict}; LR {t.statistic:.3g} vs "
            f"{t.threshold:.3g}" + (f", τ = {t.tau:.1f}" if t.tau != 1.0 else ""))


#: Columns of the calibration table and their units (``unit`` holds each row's value unit).
CALIBRATION_COLUMNS: dict[str, str | None] = {
    "robot": None, "knob": None, "wheel": None, "value": "see `unit`", "ci95_low": "see `unit`",
    "ci95_high": "see `unit`", "std": "see `unit`", "unit": None, "significant": None, "evidence": None,
}


def calibration_rows(result: CalibrationResult) -> list[dict[str, Any]]:
    """One row per fitted knob (wheel gains per wheel): value in SI units, its 95 % interval and standard
    error where the fit states one, the model-selection verdict where a test decided it."""
    t = result.tests
    rows: list[dict[str, Any]] = []

    def row(knob: str, value: float | None, unit: str, *, wheel: str | None = None, ci: Any = None,
            std: float | None = None, test: str | None = None, evidence: str = "") -> None:
        tt = t.get(test) if test else None
        rows.append({"robot": result.robot, "knob": knob, "wheel": wheel,
                     "value": None if value is None else float(value),
                     "ci95_low": None if ci is None else float(ci[0]),
                     "ci95_high": None if ci is None else float(ci[1]),
                     "std": None if std is None else float(std), "unit": unit,
                     "significant": None if tt is None else bool(tt.significant), "evidence": evidence})

    for i, side in enumerate(("left", "right")):
        row("wheel_gain", result.wheel_gain[i], "1", wheel=side, ci=result.wheel_gain_ci95[i],
            std=result.wheel_gain_std[i], evidence="segment-cluster-robust")
    row("total_delay", result.total_delay, "s", test="total_delay", evidence="likelihood-ratio test")
    row("command_latency", result.command_latency, "s", test="command_latency", evidence="likelihood-ratio test")
    row("pose_latency", result.pose_latency, "s", evidence="total delay minus command latency")
    row("deadband", result.deadband, "m/s", ci=result.deadband_interval, test="deadband",
        evidence="identifiable interval; likelihood-ratio test")
    row("pose_noise", result.pose_noise, "m", evidence="residual differences")
    row("pose_heading_noise", result.pose_heading_noise, "rad", evidence="residual differences")
    row("pose_dropout", result.pose_dropout, "1", evidence="invalid fraction")
    row("motor_noise", result.motor_noise, "1", test="motor_noise", evidence="segment bootstrap")
    row("speed_noise", result.speed_noise, "m/s", evidence="speed residual variance")
    row("odometry_noise", result.odometry_noise, "1", evidence="odometry increments vs a noise-free replay")
    return rows


def write_calibration_table(result: CalibrationResult, path: str | Path) -> Path:
    """``calibration.parquet``: :func:`calibration_rows` with each column's unit in its Parquet field
    metadata (pyarrow)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    rows = calibration_rows(result)
    fields, arrays = [], []
    for c, unit in CALIBRATION_COLUMNS.items():
        arr = pa.array([r[c] for r in rows])
        fields.append(pa.field(c, arr.type, metadata={"unit": unit} if unit else None))
        arrays.append(arr)
    out = Path(path)
    pq.write_table(pa.Table.from_arrays(arrays, schema=pa.schema(fields)), out)
    return out


def calibration_table(path: str | Path) -> Any:
    """The calibration table of a ``calibration.parquet`` (or of the directory holding it) as a pandas
    DataFrame, with ``df.attrs["units"]`` = column → unit."""
    import pyarrow.parquet as pq

    p = Path(path)
    if p.is_dir():
        p = p / "calibration.parquet"
    table = pq.read_table(p)
    df = table.to_pandas()
    df.attrs["units"] = {f.name: (f.metadata or {}).get(b"unit", b"").decode() or None for f in table.schema}
    return df


def write_calibration(result: CalibrationResult, out_dir: str | Path, *, source: str = "") -> dict[str, Path]:
    """Write ``preset.toml`` (usable as ``sim.preset`` / ``robots[].preset``), ``calibration.json``,
    ``calibration.parquet`` (:func:`write_calibration_table`), ``report.md`` and ``figures/profiles.png`` into
    ``out_dir``; returns name → path."""
    from hiercon_mj.sim import save_preset

    out = Path(out_dir)
    (out / "figures").mkdir(parents=True, exist_ok=True)
    paths = {"preset": out / "preset.toml", "json": out / "calibration.json", "report": out / "report.md",
             "figure": out / "figures" / "profiles.png"}
    g, sg, ci = result.wheel_gain, result.wheel_gain_std, result.wheel_gain_ci95
    save_preset(result.knobs, paths["preset"], comment=(
        f"hiercon calibrate: robot {result.robot!r}{' from ' + source if source else ''}\n"
        f"wheel_gain = effective rim-speed factor (gain x radius scale); 95 % intervals "
        f"[{ci[0][0]:.4f}, {ci[0][1]:.4f}] / [{ci[1][0]:.4f}, {ci[1][1]:.4f}]\n"
        f"deadband identifiable in ({result.deadband_interval[0]:g}, {result.deadband_interval[1]:g}] m/s"))
    paths["json"].write_text(json.dumps(result.to_json(), indent=2, default=float), encoding="utf-8")
    paths["table"] = write_calibration_table(result, out / "calibration.parquet")
    _profiles_figure(result, paths["figure"])
    t = result.tests
    odo = ("not fitted (kept from the base)" if result.odometry_noise is None else f"{result.odometry_noise:.4f}")
    lines = [
        f"# Calibration of robot `{result.robot}`", "",
        f"Source: `{source}`" if source else "", "",
        "| knob | fit | uncertainty / evidence |", "|---|---|---|",
        f"| wheel_gain left | {g[0]:.4f} | 95 % [{ci[0][0]:.4f}, {ci[0][1]:.4f}] (±{sg[0]:.4f} 1σ, correlation-aware; "
        f"Gauss–Newton ±{result.wheel_gain_std_jacobian[0]:.4f}) |",
        f"| wheel_gain right | {g[1]:.4f} | 95 % [{ci[1][0]:.4f}, {ci[1][1]:.4f}] (±{sg[1]:.4f} 1σ, correlation-aware; "
        f"Gauss–Newton ±{result.wheel_gain_std_jacobian[1]:.4f}) |",
        f"| total delay (command + pose) | {result.total_delay * 1e3:.0f} ms | "
        f"{_effect_row(t.get('total_delay'), 'ms', 1e3)} |",
        f"| command_latency | {result.command_latency * 1e3:.0f} ms | from wheel speeds: "
        f"{_effect_row(t.get('command_latency'), 'ms', 1e3)} |",
        f"| pose_latency | {result.pose_latency * 1e3:.0f} ms | total delay minus command latency |",
        f"| deadband | {result.deadband * 1e3:.1f} mm/s | identifiable in ({result.deadband_interval[0] * 1e3:g}, "
        f"{result.deadband_interval[1] * 1e3:g}] mm/s; {_effect_row(t.get('deadband'), 'mm/s', 1e3)} |",
        f"| pose_noise | {result.pose_noise * 1e3:.2f} mm | from residual differences |",
        f"| pose_heading_noise | {result.pose_heading_noise:.4f} rad | from residual differences |",
        f"| pose_dropout | {result.pose_dropout:.3f} | invalid fraction |",
        f"| motor_noise | {result.motor_noise:.4f} | indirect inference on measured wheel speeds; "
        f"{_effect_row(t.get('motor_noise'), '', 1.0)} |",
        f"| speed_noise | {result.speed_noise * 1e3:.2f} mm/s | intercept of the speed residual variance |",
        f"| odometry_noise | {odo} | logged odometry increments vs a noise-free replay |",
        "| wheel_speed_max | kept from the base | see the notes |",
        "",
        f"Pose residual RMS (multiple shooting, {result.segments} segments, {result.samples} residuals): "
        f"nominal {result.rms_nominal * 1e3:.2f} mm → fit {result.rms_fit * 1e3:.2f} mm; "
        f"{result.replays} replays in {result.wall_s:.1f} s.", "",
        "Wheel gain and wheel radius cannot be told apart from poses: the gain is the effective rim-speed "
        "factor and the preset sets radius_scale = 1. Effects whose absence a test at family-wise level "
        f"{ALPHA:g} does not reject are written as 0.", "",
        "![profiles](figures/profiles.png)", "",
    ]
    lines += [f"- note: {n}" for n in result.notes]
    paths["report"].write_text("\n".join(lines) + "\n", encoding="utf-8")
    return paths


def profile_title(what: str, test: EffectTest | None) -> str:
    """A calibration profile panel's title in words: whether the data show the effect ``what`` (e.g.
    ``"delay"``) and the test that decided, e.g. ``"delay: found (fit gain 12.3 > 9.88 needed)"`` or
    ``"deadband: not found, 0 written (fit gain 0 ≤ 9.88 needed)"``; the gain is the likelihood-ratio
    statistic of the module docstring against its family-wise threshold."""
    if test is None:
        return f"{what}: not tested"
    if test.significant:
        return f"{what}: found (fit gain {test.statistic:.3g} > {test.threshold:.3g} needed)"
    return f"{what}: not found, 0 written (fit gain {test.statistic:.3g} ≤ {test.threshold:.3g} needed)"


def _profiles_figure(result: CalibrationResult, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hiercon_mj import palette

    panels = [
        ("delay", result.latency_profile, 1e3, "total delay = command + pose latency [ms]",
         "pose residual sum of squares [m²]", result.total_delay, result.tests.get("total_delay")),
        ("command latency", result.speed_latency_profile, 1e3, "command latency [ms]",
         "wheel-speed residual sum of squares [m²/s²]", result.command_latency, result.tests.get("command_latency")),
        ("deadband", result.deadband_profile, 1e3, "deadband (grid: one value per present command level) [mm/s]",
         "pose residual sum of squares [m²]", result.deadband, result.tests.get("deadband")),
    ]
    panels = [pn for pn in panels if pn[1]]
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 3.8), squeeze=False)
    for ax, (what, prof, scale, xlabel, ylabel, chosen, test) in zip(axes[0], panels, strict=True):
        keys = sorted(prof)
        vals = np.array([prof[k] for k in keys])
        ax.plot(np.array(keys) * scale, vals, "o-", color="#444444", ms=4)
        kbest = min(prof, key=prof.get)
        ax.plot([kbest * scale], [prof[kbest]], "o", ms=9, mfc="none", color=palette.series_style(0)["color"],
                label="best grid value")
        if chosen in prof:
            ax.plot([chosen * scale], [prof[chosen]], "s", ms=7, color=palette.series_style(1)["color"],
                    label="written to the preset")
        ax.set_title(profile_title(what, test), fontsize=9)
        if np.all(vals > 0):
            ax.set_yscale("log")
        ax.set_xlabel(xlabel, fontsize=8)
        ax.set_ylabel(ylabel, fontsize=8)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    fig.suptitle(f"calibration profiles, robot {result.robot} (at the fitted gains)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
