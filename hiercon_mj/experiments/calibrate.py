r"""Fitting the simulator's sim-to-real knobs to a recorded run.

What is fitted, and how (one robot; :class:`~hiercon_mj.sim.RobotKnobs` names):

* ``wheel_gain`` (left, right) — by ``scipy.optimize.least_squares`` on the pose residuals of a
  multiple-shooting replay (:mod:`hiercon_mj.experiments.replay`): observed (x, y, θ·s) minus the
  replay's, s = ``heading_scale`` [m/rad]. From poses alone a wheel's motor gain and its radius scale
  are indistinguishable (both scale the rim speed, and the firmware's measured speed sees neither), so
  the fit gives the *effective* rim-speed factor gain × radius_scale and writes it as ``wheel_gain``
  with ``radius_scale`` = 1.
* ``command_latency`` and ``pose_latency`` — the pose fit sees only their sum (both delay the observed
  motion), found on a grid over whole command periods (the radio sends on its ticks, so finer latencies
  are not identifiable). The measured wheel speeds are not delayed by the pose source, so a second
  profile over the same grid (wheel-speed residuals) gives the command latency; the pose latency is the
  rest, in whole observation periods. Both profiles are reported.
* ``deadband`` — a grid over the quantized command levels the log actually contains: the cost is
  piecewise constant in the deadband (commands are whole 5 mm/s radio steps), so only the interval
  between two present levels is identifiable; the interval is reported and its midpoint written.
* noise levels, from residuals at the fit: ``pose_noise`` / ``pose_heading_noise`` from the first
  differences of the pose residual (white pose noise has var(Δr) = 2σ², the replay's drift over one
  observation period is orders of magnitude smaller); ``pose_dropout`` = the invalid fraction;
  ``motor_noise`` and ``speed_noise`` from the measured wheel speeds: the residual variance is regressed
  on the squared set-point, var = c·m²·v² + s², with the PI loop's filtering factor c found by
  simulation (a replay with a known motor noise) — indirect inference.

Uncertainty of the gains: the Gauss–Newton covariance s²(JᵀJ)⁻¹ at the optimum (J the finite-difference
Jacobian, s² the residual variance) and a segment bootstrap: segments resampled with replacement, each
resample's gain from one linearised Gauss–Newton step at the optimum (not a full refit; exact for a
residual linear in the gains, and the pose residual is nearly linear near the optimum). The bootstrap
respects the correlation of residuals within a segment, the Jacobian covariance does not (it is a lower
bound when residuals are correlated).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import least_squares

from hiercon_mj.errors import ConfigError
from hiercon_mj.experiments.replay import ReplayData, Replayer, pose_residuals


@dataclasses.dataclass
class CalibrationResult:
    """The fit (see the module docstring). Lengths in m, times in s, speeds in m/s.

    ``knobs`` is the fitted :class:`~hiercon_mj.sim.RobotKnobs` (what :func:`write_preset` saves).
    ``rms_nominal`` / ``rms_fit``: pose residual RMS [m] (x, y, θ·heading_scale pooled) of the
    multiple-shooting replay with the base knobs and with the fit.
    """

    robot: str
    knobs: Any
    wheel_gain: tuple[float, float]
    wheel_gain_std: tuple[float, float]
    wheel_gain_std_bootstrap: tuple[float, float]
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
    rms_nominal: float
    rms_fit: float
    segments: int
    samples: int
    replays: int
    wall_s: float
    notes: list[str]

    def to_json(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        from hiercon_mj.config import to_mapping

        d["knobs"] = to_mapping(self.knobs)
        d["latency_profile"] = {f"{k:g}": v for k, v in self.latency_profile.items()}
        d["speed_latency_profile"] = {f"{k:g}": v for k, v in self.speed_latency_profile.items()}
        d["deadband_profile"] = {f"{k:g}": v for k, v in self.deadband_profile.items()}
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


def _zero_result(data: ReplayData) -> Any:
    from hiercon_mj.experiments.replay import ReplayResult

    M = len(data.t_obs)
    return ReplayResult(np.zeros((M, 3)), np.zeros((M, 2)))


def deadband_candidates(data: ReplayData, deadband_max: float) -> list[tuple[float, tuple[float, float]]]:
    """``(deadband value, identifiable interval)`` per distinguishable deadband up to ``deadband_max``.

    The first is 0 (nothing zeroed); each further one zeroes every quantized level of the log up to a
    present level L_k and keeps L_{k+1}: any deadband in (L_k, L_{k+1}] acts the same; the value is the
    interval's midpoint.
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
) -> CalibrationResult:
    """Fit wheel gains, command latency, deadband and noise levels to one robot's recorded run.

    Args:
        data: from :func:`hiercon_mj.experiments.replay.load_replay_data`.
        base: the knobs the fit starts from and keeps for what it does not fit (top speeds, odometry);
            default ``preset("nominal")``.
        latency_max: largest command latency of the grid [s] (the grid step is the command period).
        deadband_max: largest deadband considered [m/s].
        segment_s: multiple-shooting segment length [s].
        heading_scale: weight of the heading residual [m/rad].
        bootstrap: segment-bootstrap resamples (0: none).
        seed: seeds the bootstrap and the motor-noise calibration replay.
        noise: estimate the noise levels (else they are copied from ``base``).

    Raises:
        ConfigError: too short a log (fewer than two segments' worth of valid samples), bad options.
    """
    from hiercon_mj.sim import preset

    t0 = time.perf_counter()
    base = base if base is not None else preset("nominal")
    for name, v in (("latency_max", latency_max), ("deadband_max", deadband_max)):
        if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
            raise ConfigError(f"`{name}` must be a finite number >= 0, got {v!r}")
    if not (isinstance(bootstrap, int) and bootstrap >= 0):
        raise ConfigError(f"`bootstrap` must be an integer >= 0, got {bootstrap!r}")
    rep = Replayer(data, segment_s=segment_s)
    try:
        return _calibrate(data, rep, base=base, latency_max=latency_max, deadband_max=deadband_max,
                          segment_s=segment_s, heading_scale=heading_scale, bootstrap=bootstrap, seed=seed,
                          noise=noise, t0=t0)
    finally:
        rep.close()


def _calibrate(data: ReplayData, rep: Replayer, *, base: Any, latency_max: float, deadband_max: float,
               segment_s: float, heading_scale: float, bootstrap: int, seed: int, noise: bool,
               t0: float) -> CalibrationResult:
    if len(rep.segs) < 2:
        raise ConfigError(f"the log of robot {data.robot!r} is too short to calibrate: "
                          f"{data.duration:.2f} s gives {len(rep.segs)} segment(s) of {segment_s:g} s (need >= 2)")
    prob = _Problem(data, rep, base, heading_scale)
    cp = float(data.sim.command_period)
    n_lat = int(math.floor(latency_max / cp + 1e-9))
    latencies = [round(k * cp, 12) for k in range(n_lat + 1)]
    dbs = deadband_candidates(data, deadband_max)
    notes: list[str] = []

    def fit(lat: float, db: float, x0: np.ndarray) -> Any:
        return least_squares(prob.residual, x0, args=(lat, db), bounds=([0.3, 0.3], [2.0, 2.0]),
                             diff_step=1e-3, xtol=1e-6, ftol=1e-8, max_nfev=30)

    def sse(gains: np.ndarray, lat: float, db: float) -> float:
        r = prob.residual(gains, lat, db)
        return float(r @ r)

    x = np.array(base.wheel_gain, float)
    r_nom = prob.residual(x, float(base.command_latency), float(base.deadband))
    rms_nominal = float(np.sqrt(np.mean(r_nom**2)))
    # Coordinate descent: gains by least squares at the current (latency, deadband); then each grid's
    # profile at the current gains (one replay per grid point); repeat until both grid choices are stable.
    lat_best, db_best = 0.0, 0.0
    best = fit(lat_best, db_best, x)
    x = best.x
    lat_profile: dict[float, float] = {}
    db_profile: dict[float, float] = {}
    for _ in range(4):
        lat_profile = {lat: sse(x, lat, db_best) for lat in latencies}
        new_lat = min(lat_profile, key=lat_profile.get)
        db_profile = {db: sse(x, new_lat, db) for db, _ in dbs}
        new_db = min(db_profile, key=db_profile.get)
        best = fit(new_lat, new_db, x)
        x = best.x
        changed = (new_lat, new_db) != (lat_best, db_best)
        lat_best, db_best = new_lat, new_db
        if not changed:
            break
    else:
        notes.append("latency/deadband coordinate descent did not settle in 4 rounds")
    gains = best.x
    r = prob.residual(gains, lat_best, db_best)
    fit_result = prob.last
    rms_fit = float(np.sqrt(np.mean(r**2)))
    db_interval = next(iv for v, iv in dbs if v == db_best)
    # The pose fit sees the total delay (command latency + pose-source latency: both delay the observed
    # motion). The measured wheel speeds are not delayed by the pose source, and do not see the gain
    # (back-EMF measures set-point × (1 + noise)), so their residual picks the command latency alone.
    total_delay = lat_best
    speed_profile: dict[float, float] = {}
    cmd_lat = total_delay
    pose_lat = 0.0
    valid_speeds = np.all(np.isfinite(data.speeds), axis=1)
    if valid_speeds.sum() >= 10:
        for lat in latencies:
            sim = rep.run(prob.knobs(gains, lat, db_best), speeds=True)
            e = (data.speeds - sim.speeds)[valid_speeds]
            speed_profile[lat] = float(np.sum(e[np.isfinite(e)] ** 2))
        cmd_lat = min(speed_profile, key=speed_profile.get)
        obs_dt = float(data.sim.observation_period)
        pose_lat = max(0.0, round((total_delay - cmd_lat) / obs_dt) * obs_dt)
        if cmd_lat > total_delay + 1e-9:
            notes.append(f"wheel speeds say command latency {cmd_lat * 1e3:.0f} ms > the poses' total delay "
                         f"{total_delay * 1e3:.0f} ms; pose latency set to 0")
    else:
        notes.append("no measured wheel speeds: the fitted latency is the total delay (command + pose source)")
    if db_best == 0.0 and len(dbs) == 1:
        notes.append("no quantized command level below deadband_max: the deadband is not identifiable")

    # uncertainty: Jacobian covariance and linearised segment bootstrap
    J = np.asarray(best.jac, float)
    m, p = J.shape
    s2 = float(r @ r) / max(1, m - p)
    JTJ = J.T @ J
    try:
        cov = s2 * np.linalg.inv(JTJ)
        std = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    except np.linalg.LinAlgError:
        std = np.full(2, np.nan)
        notes.append("the Jacobian at the optimum is singular: a wheel gain is not identifiable from this log")
    rng = np.random.default_rng(seed)
    nseg = len(rep.segs)
    rowseg = prob.row_segment
    Js = [J[rowseg == k] for k in range(nseg)]
    rs = [r[rowseg == k] for k in range(nseg)]
    JtJ_s = np.array([a.T @ a for a in Js])
    Jtr_s = np.array([a.T @ b for a, b in zip(Js, rs, strict=True)])
    boots = []
    for _ in range(bootstrap):
        pick = rng.integers(0, nseg, size=nseg)
        A = JtJ_s[pick].sum(axis=0)
        b = Jtr_s[pick].sum(axis=0)
        try:
            boots.append(gains + np.linalg.solve(A, b))
        except np.linalg.LinAlgError:
            continue
    std_boot = np.std(np.array(boots), axis=0) if len(boots) > 1 else np.full(2, np.nan)

    # noise levels
    if noise:
        pn, hn = _pose_noise(data, fit_result, rep)
        dropout = float(1.0 - np.mean(data.valid))
        mn, sn = _wheel_noise(data, rep, prob, gains, cmd_lat, db_best, seed=seed, notes=notes)
    else:
        pn, hn, dropout, mn, sn = (base.pose_noise, base.pose_heading_noise, base.pose_dropout, base.motor_noise,
                                   base.speed_noise)
    knobs = prob.knobs(gains, cmd_lat, db_best).replace(
        pose_noise=pn, pose_heading_noise=hn, pose_dropout=min(dropout, 0.999), motor_noise=min(mn, 0.49),
        speed_noise=sn, odometry_noise=base.odometry_noise, pose_latency=pose_lat)
    return CalibrationResult(
        robot=data.robot, knobs=knobs, wheel_gain=(float(gains[0]), float(gains[1])),
        wheel_gain_std=(float(std[0]), float(std[1])),
        wheel_gain_std_bootstrap=(float(std_boot[0]), float(std_boot[1])),
        command_latency=float(cmd_lat), pose_latency=float(pose_lat), total_delay=float(total_delay),
        latency_profile=lat_profile, speed_latency_profile=speed_profile, deadband=float(db_best),
        deadband_interval=(float(db_interval[0]), float(db_interval[1])), deadband_profile=db_profile,
        pose_noise=float(pn), pose_heading_noise=float(hn), pose_dropout=float(dropout), motor_noise=float(mn),
        speed_noise=float(sn), rms_nominal=rms_nominal, rms_fit=rms_fit, segments=nseg, samples=int(m),
        replays=rep.n_evals, wall_s=time.perf_counter() - t0, notes=notes)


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


def _speed_moments(meas: np.ndarray, pred: np.ndarray, valid: np.ndarray) -> tuple[float, float, float]:
    """Least-squares (slope, intercept, slope standard error) of e² on v² (e = measured − simulated wheel
    speed, v = simulated)."""
    e = (meas - pred)[valid].ravel()
    v = pred[valid].ravel()
    ok = np.isfinite(e) & np.isfinite(v)
    e, v = e[ok], v[ok]
    if len(e) < 10:
        return math.nan, math.nan, math.nan
    A = np.column_stack([v**2, np.ones_like(v)])
    coef, *_ = np.linalg.lstsq(A, e**2, rcond=None)
    res = e**2 - A @ coef
    cov = float(res @ res) / max(1, len(e) - 2) * np.linalg.pinv(A.T @ A)
    return float(coef[0]), float(coef[1]), float(math.sqrt(max(cov[0, 0], 0.0)))


def _wheel_noise(data: ReplayData, rep: Replayer, prob: _Problem, gains: np.ndarray, lat: float, db: float,
                 *, seed: int, notes: list[str], m0: float = 0.05) -> tuple[float, float]:
    """(motor_noise, speed_noise) by indirect inference on the measured wheel speeds.

    When the slope is within two standard errors of zero (the speed noise swamps the motor noise), the
    motor noise is reported as 0 and a note gives the 2-sigma upper bound.
    """
    if not np.isfinite(data.speeds).any():
        notes.append("no measured wheel speeds: motor and speed noise not estimated (0)")
        return 0.0, 0.0
    clean = rep.run(prob.knobs(gains, lat, db), speeds=True)
    valid = np.all(np.isfinite(data.speeds), axis=1)
    slope, icpt, se = _speed_moments(data.speeds, clean.speeds, valid)
    noisy = rep.run(prob.knobs(gains, lat, db).replace(motor_noise=m0), seed=seed + 1, speeds=True)
    slope0, _, _ = _speed_moments(noisy.speeds, clean.speeds, valid)
    c = slope0 / m0**2 if slope0 > 0 else math.nan
    speed = math.sqrt(max(icpt, 0.0))
    if not (math.isfinite(c) and c > 0):
        notes.append("the speed loop filters the motor noise out of the measured speeds: motor noise not estimated")
        return 0.0, float(speed)
    if not slope > 2.0 * se:
        bound = math.sqrt(max(slope + 2.0 * se, 0.0) / c)
        notes.append(f"motor noise not resolved against the speed noise: < {bound:.3f} (2 sigma); written as 0")
        return 0.0, float(speed)
    return float(math.sqrt(slope / c)), float(speed)


def write_calibration(result: CalibrationResult, out_dir: str | Path, *, source: str = "") -> dict[str, Path]:
    """Write ``preset.toml`` (usable as ``sim.preset`` / ``robots[].preset``), ``calibration.json``,
    ``report.md`` and ``figures/profiles.png`` into ``out_dir``; returns name → path."""
    from hiercon_mj.sim import save_preset

    out = Path(out_dir)
    (out / "figures").mkdir(parents=True, exist_ok=True)
    paths = {"preset": out / "preset.toml", "json": out / "calibration.json", "report": out / "report.md",
             "figure": out / "figures" / "profiles.png"}
    g, sg, sb = result.wheel_gain, result.wheel_gain_std, result.wheel_gain_std_bootstrap
    save_preset(result.knobs, paths["preset"], comment=(
        f"hiercon calibrate: robot {result.robot!r}{' from ' + source if source else ''}\n"
        f"wheel_gain = effective rim-speed factor (gain x radius scale), +- {sg[0]:.4f} / {sg[1]:.4f} (Jacobian), "
        f"+- {sb[0]:.4f} / {sb[1]:.4f} (segment bootstrap)\n"
        f"deadband identifiable in ({result.deadband_interval[0]:g}, {result.deadband_interval[1]:g}] m/s"))
    paths["json"].write_text(json.dumps(result.to_json(), indent=2, default=float), encoding="utf-8")
    _profiles_figure(result, paths["figure"])
    lines = [
        f"# Calibration of robot `{result.robot}`", "",
        f"Source: `{source}`" if source else "", "",
        "| knob | fit | uncertainty (1σ) |", "|---|---|---|",
        f"| wheel_gain left | {g[0]:.4f} | ±{sg[0]:.4f} (Jacobian), ±{sb[0]:.4f} (bootstrap) |",
        f"| wheel_gain right | {g[1]:.4f} | ±{sg[1]:.4f} (Jacobian), ±{sb[1]:.4f} (bootstrap) |",
        f"| command_latency | {result.command_latency * 1e3:.0f} ms | grid step = command period (from wheel speeds) |",
        f"| pose_latency | {result.pose_latency * 1e3:.0f} ms | total delay {result.total_delay * 1e3:.0f} ms "
        f"from poses minus command latency |",
        f"| deadband | {result.deadband * 1e3:.1f} mm/s | identifiable in ({result.deadband_interval[0] * 1e3:g}, "
        f"{result.deadband_interval[1] * 1e3:g}] mm/s |",
        f"| pose_noise | {result.pose_noise * 1e3:.2f} mm | from residual differences |",
        f"| pose_heading_noise | {result.pose_heading_noise:.4f} rad | from residual differences |",
        f"| pose_dropout | {result.pose_dropout:.3f} | invalid fraction |",
        f"| motor_noise | {result.motor_noise:.4f} | indirect inference on measured wheel speeds |",
        f"| speed_noise | {result.speed_noise * 1e3:.2f} mm/s | intercept of the speed residual variance |",
        "",
        f"Pose residual RMS (multiple shooting, {result.segments} segments, {result.samples} residuals): "
        f"nominal {result.rms_nominal * 1e3:.2f} mm → fit {result.rms_fit * 1e3:.2f} mm; "
        f"{result.replays} replays in {result.wall_s:.1f} s.", "",
        "Wheel gain and wheel radius cannot be told apart from poses: the gain is the effective rim-speed "
        "factor and the preset sets radius_scale = 1.", "",
        "![profiles](figures/profiles.png)", "",
    ]
    lines += [f"- note: {n}" for n in result.notes]
    paths["report"].write_text("\n".join(lines) + "\n", encoding="utf-8")
    return paths


def _profiles_figure(result: CalibrationResult, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.5))
    lat = sorted(result.latency_profile)
    axes[0].plot(np.array(lat) * 1e3, [result.latency_profile[k] for k in lat], "o-")
    axes[0].set_xlabel("command latency [ms]")
    axes[0].set_ylabel("residual sum of squares [m²]")
    axes[0].set_yscale("log")
    db = sorted(result.deadband_profile)
    axes[1].plot(np.array(db) * 1e3, [result.deadband_profile[k] for k in db], "o-")
    axes[1].set_xlabel("deadband [mm/s]")
    axes[1].set_yscale("log")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    fig.suptitle(f"calibration profiles, robot {result.robot} (at the fitted gains)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
