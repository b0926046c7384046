r"""Driver-layer compensation of a calibrated Elisa-3: the wheel map and the PC-side wheel-speed loop.

The same code runs in front of the MuJoCo driver and the lab driver (:class:`CompensatedDriver` wraps any
:class:`~hiercon_mj.drivers.base.Driver`; ``drivers/registry.py`` wraps when ``[sim]`` / ``[lab]`` name
compensation presets). Between the tracker's wheel speeds ``r`` [m/s] (what the wheels should *do*) and
the radio speed byte::

    r ─► wheel loop (optional): u = r·(1 + η) (PI: η integrates e/r̄) or r + Kp·e (the thesis's P loop), e = r̄ − ȳ
      ─► inverse gain: u_l / g_l, u_r / g_r                       (g = fitted rim-speed factor per wheel)
      ─► curvature-keeping saturation: both wheels × s, s = min(1, v_max / max|u|)
      ─► deadband pre-compensation + 5 mm/s quantization with error feedback (sigma-delta per wheel)
      ─► radio byte (a whole number of 5 mm/s steps: the driver's own quantizer leaves it unchanged)

*Inverse gain*: the calibration (:mod:`hiercon_mj.experiments.calibrate`) fits the effective rim-speed
factor g per wheel (true rim speed / commanded); commanding ``r / g`` makes the true speed ``r``.
Scaling both wheels by one factor afterwards keeps their ratio, hence the true curvature.

*Deadband and quantization*: the firmware drops set-points with ``|v| < deadband`` and the radio sends
whole counts of :data:`~hiercon_mj.wheels.SPEED_UNIT`. Per wheel, the wanted speed plus the carried
error is rounded to the nearest *reachable* level — 0 or a count whose speed is at least the deadband —
and the difference is carried to the next command (clipped to one deadband or one unit, and dropped
when the wanted speed changes sign or is exactly 0, so a stop is an exact stop). The time average of
what the wheel receives is then the wanted speed, not its rounding.

*Latency*: the fitted command latency is not undone here (a prediction of the tracker's next output
would need the tracker); it is used by the wheel loop to align the commanded and the measured speeds.

*Wheel loop* (:class:`WheelLoop`): the measured rim speeds ``ȳ`` come from the pose source (mocap): over
a window of W seconds, the forward speed is the forward travel (each sample step's displacement along
its mid heading, summed) / W and the turn rate the heading change unwrapped per sample / W (exact for
turn rates below π / Δ, :meth:`WheelLoop.update`); ``y_l = v − ωL/2``, ``y_r = v + ωL/2``. The firmware's own wheel
speeds are back-EMF readings that share the motor's calibration error (they see neither gain nor radius
errors, :mod:`hiercon_mj.sim.knobs`), so they cannot correct it and are not used. The reference ``r̄``
is the mean of the wanted speeds over the same window, shifted by the fitted latency. The loop runs at
the estimator rate (every fresh pose sample, Δ = observation period). Stability is argued in
:func:`loop_poles` (the closed loop is linear in the per-wheel error; its poles are checked inside the
unit circle for every plant gain the refusal rules allow).

Refusals (:class:`~hiercon_mj.errors.ConfigError`, nothing applied silently; each names the key and the
value): a preset for another robot or another radio address, a preset without an address applied to a lab
robot (a lab robot takes only a map calibrated on it: the manoeuvre in the lab writes the robot's address),
fitted gains outside :data:`GAIN_RANGE`, a ``wheel_gain`` that is not exactly two numbers, a
``wheel_gain_ci95`` that is not two (low, high) pairs holding the gain, a calibration with less than
:data:`MIN_EXCITATION_S` (or a non-finite amount) of commanded motion, a deadband of
:data:`DEADBAND_LIMIT` or more, a malformed file; ``wheel_loop`` or ``compensation_predict`` without
presets.
"""

from __future__ import annotations

import collections
import dataclasses
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hiercon_mj.config import read_toml, write_toml
from hiercon_mj.drivers.base import Driver, Observation, WheelSpeeds
from hiercon_mj.errors import ConfigError
from hiercon_mj.wheels import SPEED_MAX_COUNT, SPEED_UNIT

__all__ = [
    "DEADBAND_LIMIT",
    "GAIN_RANGE",
    "MIN_EXCITATION_S",
    "CompensatedDriver",
    "LoopGains",
    "WheelLoop",
    "WheelMap",
    "load_wheel_map",
    "loop_poles",
    "save_wheel_map",
]

#: Plausible fitted rim-speed factors [-]: outside this a preset is refused (a broken fit or robot).
GAIN_RANGE = (0.5, 1.5)
#: Least commanded motion [s] in the calibration a preset comes from.
MIN_EXCITATION_S = 4.0
#: Largest plausible firmware deadband [m/s] (exclusive): a sixth of the Elisa-3's 0.6 m/s top rim speed
#: (shared/reference/elisa3.md: "max speed 60 cm/s"; 133.33 rad/s × 4.5 mm). A deadband that wide leaves no
#: usable low-speed range (every command below 0.1 m/s would be stepped up to it), and it is 2.5 × the
#: calibration's default search range (``hiercon calibrate --deadband-max 0.04``): a broken fit or robot.
DEADBAND_LIMIT = 0.1
_KEYS = {"robot", "address", "wheel_gain", "wheel_gain_ci95", "deadband", "command_latency", "pose_latency",
         "excitation_s", "source"}


@dataclasses.dataclass(frozen=True)
class WheelMap:
    """The calibrated map of one robot (what a compensation preset holds).

    Attributes:
        robot: robot name the calibration was made for.
        wheel_gain: fitted rim-speed factor (left, right) [-]: true rim speed / commanded.
        deadband: firmware deadband per wheel (left, right) [m/s] (commands with |v| below it do not move
            that wheel); one number = both wheels (stored as a pair).
        command_latency: command → effect delay [s]; pose_latency: pose-source age [s].
        excitation_s: commanded motion in the calibration log [s] (keyword only, required: a finite number
            >= :data:`MIN_EXCITATION_S`; a hand-written map of known knobs states the excitation of the
            calibration it stands for).
        address: radio address of the robot (lab), or ``None`` (simulation).
        wheel_gain_ci95: the fit's 95 % interval per wheel, ``((lo, hi), (lo, hi))`` with lo <= gain <= hi,
            or ``None``.
        source: where the calibration came from (free text).

    Raises:
        ConfigError: a gain outside :data:`GAIN_RANGE`, too little excitation, or a malformed value.
    """

    robot: str
    wheel_gain: tuple[float, float]
    deadband: tuple[float, float] | float = 0.0
    command_latency: float = 0.0
    pose_latency: float = 0.0
    address: int | None = None
    wheel_gain_ci95: tuple[tuple[float, float], tuple[float, float]] | None = None
    source: str = ""
    excitation_s: float = dataclasses.field(kw_only=True)

    def __post_init__(self) -> None:
        if not (isinstance(self.robot, str) and self.robot):
            raise ConfigError(f"compensation preset: `robot` must be a robot name, got {self.robot!r}")
        g = self.wheel_gain
        if not (len(g) == 2 and all(isinstance(v, int | float) and math.isfinite(v) for v in g)):
            raise ConfigError(f"compensation preset of robot {self.robot!r}: `wheel_gain` must be two numbers, "
                              f"got {g!r}")
        lo, hi = GAIN_RANGE
        for side, v in zip(("left", "right"), g, strict=True):
            if not lo <= v <= hi:
                raise ConfigError(f"compensation preset of robot {self.robot!r} refused: implausible fitted "
                                  f"{side} wheel gain {v:g} (outside {lo:g}-{hi:g}; a broken fit or robot)")
        db = self.deadband
        if isinstance(db, int | float) and not isinstance(db, bool):
            db = (db, db)
        if not (isinstance(db, list | tuple) and len(db) == 2):
            raise ConfigError(f"compensation preset of robot {self.robot!r}: `deadband` must be one number or two "
                              f"(left, right) [m/s], got {self.deadband!r}")
        object.__setattr__(self, "deadband", tuple(db))
        for name, v in (("deadband", db[0]), ("deadband", db[1]), ("command_latency", self.command_latency),
                        ("pose_latency", self.pose_latency)):
            if not (isinstance(v, int | float) and math.isfinite(v) and 0 <= v < 1):
                raise ConfigError(f"compensation preset of robot {self.robot!r}: `{name}` must be in [0, 1), "
                                  f"got {v!r}")
        for side, v in zip(("left", "right"), db, strict=True):
            if not v < DEADBAND_LIMIT:
                raise ConfigError(f"compensation preset of robot {self.robot!r} refused: implausible `deadband` = "
                                  f"{v!r} m/s ({side} wheel; must be < {DEADBAND_LIMIT:g} m/s, a sixth of the "
                                  "Elisa-3's 0.6 m/s top speed; a broken fit or robot)")
        x = self.excitation_s
        if not (isinstance(x, int | float) and math.isfinite(x)):
            raise ConfigError(f"compensation preset of robot {self.robot!r}: `excitation_s` must be the finite "
                              f"commanded motion of its calibration [s], got {x!r}")
        if not x >= MIN_EXCITATION_S:
            raise ConfigError(f"compensation preset of robot {self.robot!r} refused: too little excitation in its "
                              f"calibration (`excitation_s` = {x!r} s of commanded motion, need >= "
                              f"{MIN_EXCITATION_S:g} s)")
        ci = self.wheel_gain_ci95
        if ci is not None:
            ok = (len(ci) == 2 and all(len(p) == 2 for p in ci)
                  and all(isinstance(v, int | float) and math.isfinite(v) for p in ci for v in p))
            if not ok:
                raise ConfigError(f"compensation preset of robot {self.robot!r}: `wheel_gain_ci95` must be two "
                                  f"(low, high) pairs, got {ci!r}")
            for side, (lo_, hi_), v in zip(("left", "right"), ci, g, strict=True):
                if not lo_ <= v <= hi_:
                    raise ConfigError(f"compensation preset of robot {self.robot!r} refused: `wheel_gain_ci95` "
                                      f"{side} [{lo_:g}, {hi_:g}] does not hold the {side} `wheel_gain` {v:g}")
        if self.address is not None and not (isinstance(self.address, int) and 0 < self.address <= 0xFFFF):
            raise ConfigError(f"compensation preset of robot {self.robot!r}: `address` must be in 1..65535, "
                              f"got {self.address!r}")

    def check_for(self, robot: str, address: int | None = None) -> None:
        """Refuse to apply this map to another robot or another radio address (``ConfigError``)."""
        if robot != self.robot:
            raise ConfigError(f"compensation preset is for robot {self.robot!r}, refused for robot {robot!r}")
        if address is not None and self.address is not None and address != self.address:
            raise ConfigError(f"compensation preset of robot {robot!r} is for radio address {self.address}, "
                              f"refused for the robot at address {address}")


def save_wheel_map(m: WheelMap, path: str | Path, *, comment: str = "") -> Path:
    """Write ``m`` as a compensation preset TOML file (:func:`load_wheel_map` reads it back equal)."""
    data: dict[str, Any] = {"robot": m.robot, "wheel_gain": list(m.wheel_gain), "deadband": list(m.deadband),
                            "command_latency": m.command_latency, "pose_latency": m.pose_latency,
                            "excitation_s": m.excitation_s, "source": m.source}
    if m.address is not None:
        data["address"] = m.address
    if m.wheel_gain_ci95 is not None:
        data["wheel_gain_ci95"] = [list(p) for p in m.wheel_gain_ci95]
    return write_toml(path, data, comment=comment or "hiercon compensation preset (wheel map of one robot)")


def load_wheel_map(path: str | Path, *, robot: str | None = None, address: int | None = None) -> WheelMap:
    """Read a compensation preset; with ``robot`` (and ``address``) refuse one made for another robot.

    Raises:
        ConfigError: missing file, unknown key, bad value, implausible gains, too little excitation,
            another robot or address (file and reason named).
    """
    data = read_toml(Path(path), what="compensation preset")
    unknown = sorted(set(data) - _KEYS)
    if unknown:
        raise ConfigError(f"{path}: unknown key `{unknown[0]}` in compensation preset; "
                          f"keys: {', '.join(sorted(_KEYS))}")
    for key in ("robot", "wheel_gain", "excitation_s"):
        if key not in data:
            raise ConfigError(f"{path}: compensation preset has no `{key}`")
    g = data["wheel_gain"]
    if not (isinstance(g, list) and len(g) == 2):
        raise ConfigError(f"{path}: `wheel_gain` must be two numbers (left, right), got {g!r}")
    ci = data.get("wheel_gain_ci95")
    if ci is not None and not (isinstance(ci, list) and len(ci) == 2
                               and all(isinstance(p, list) and len(p) == 2 for p in ci)):
        raise ConfigError(f"{path}: `wheel_gain_ci95` must be two (low, high) pairs, got {ci!r}")
    try:
        m = WheelMap(
            robot=data["robot"], wheel_gain=(float(g[0]), float(g[1])),
            deadband=_deadband_value(data.get("deadband", 0.0)),
            command_latency=float(data.get("command_latency", 0.0)),
            pose_latency=float(data.get("pose_latency", 0.0)), excitation_s=float(data["excitation_s"]),
            address=data.get("address"), source=str(data.get("source", "")),
            wheel_gain_ci95=None if ci is None else ((float(ci[0][0]), float(ci[0][1])),
                                                     (float(ci[1][0]), float(ci[1][1]))))
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from exc
    except (TypeError, ValueError, IndexError, KeyError) as exc:
        raise ConfigError(f"{path}: malformed compensation preset ({exc})") from exc
    if robot is not None:
        try:
            m.check_for(robot, address)
        except ConfigError as exc:
            raise ConfigError(f"{path}: {exc}") from exc
    return m


def _deadband_value(v: Any) -> tuple[float, float] | float:
    """A preset's ``deadband``: one number (both wheels) or two (left, right) [m/s]."""
    if isinstance(v, list):
        if len(v) != 2:
            raise ConfigError(f"`deadband` must be one number or two (left, right) [m/s], got {v!r}")
        return (float(v[0]), float(v[1]))
    return float(v)


# --------------------------------------------------------------------------------------------- the map
def _levels(deadband: float) -> int:
    """Smallest count the firmware does not drop (|count · unit| >= deadband)."""
    return max(1, math.ceil(deadband / SPEED_UNIT - 1e-9))


def _reachable(v: float, min_count: int) -> int:
    """Signed count nearest to ``v`` [m/s] among 0 and ±(min_count..127)."""
    c = min(SPEED_MAX_COUNT, math.floor(abs(v) / SPEED_UNIT + 0.5))
    if 0 < c < min_count:
        c = min_count if abs(v) >= 0.5 * min_count * SPEED_UNIT else 0
    return -c if v < 0 else c


class MapState:
    """Per-robot state of :meth:`WheelMap`-based commanding: the carried quantization error per wheel [m/s]."""

    def __init__(self) -> None:
        self.carry = [0.0, 0.0]
        self.last = [0.0, 0.0]

    def reset(self) -> None:
        self.carry = [0.0, 0.0]
        self.last = [0.0, 0.0]


def map_wheels(m: WheelMap, ws: WheelSpeeds, state: MapState, *, speed_max: float,
               dither: bool = True) -> WheelSpeeds:
    """Radio set-points [m/s] (whole 5 mm/s counts) that make the wheels turn at ``ws`` [m/s].

    Inverse gain, curvature-keeping saturation at ``speed_max`` [m/s] of the *commanded* speeds, deadband
    pre-compensation and quantization with error feedback (module docstring); ``state`` carries the
    error between calls.
    """
    u = [ws.left / m.wheel_gain[0], ws.right / m.wheel_gain[1]]
    peak = max(abs(u[0]), abs(u[1]))
    if peak > speed_max:
        s = speed_max / peak
        u = [u[0] * s, u[1] * s]
    out = []
    for w in range(2):
        n_min = _levels(m.deadband[w])  # type: ignore[index]
        clip = max(SPEED_UNIT, n_min * SPEED_UNIT)
        want = u[w]
        if want == 0.0 or (want > 0) != (state.last[w] > 0) or not dither:
            state.carry[w] = 0.0
        state.last[w] = want
        c = _reachable(want + state.carry[w], n_min)
        sent = c * SPEED_UNIT
        state.carry[w] = min(clip, max(-clip, want + state.carry[w] - sent)) if (dither and want != 0.0) else 0.0
        out.append(sent)
    return WheelSpeeds(out[0], out[1])


# ------------------------------------------------------------------------------------- the wheel loop
@dataclasses.dataclass(frozen=True)
class LoopGains:
    """Wheel-loop design, per wheel, at the estimator rate.

    ``mode``: "pi" (u = r (1 + η) + kp·e, η += ki·Δ·e/r̄ while |r̄| >= ``v_min`` [m/s] and the command is
    not saturated, |η| <= ``i_max``: the integral acts on the relative error, so it is a gain trim and
    right in reverse and at any speed) or "p" (the thesis's proportional loop, u = r + kp·e).
    ``window`` [s]: the mocap differentiation window.
    Defaults: see :func:`loop_poles` (stable for every plant gain in :data:`GAIN_RANGE` / 0.75..1.33
    of the map's, with the window's delay).
    """

    mode: str = "pi"
    kp: float = 0.0
    ki: float = 1.0
    window: float = 0.5
    i_max: float = 0.3
    v_min: float = 0.02

    def __post_init__(self) -> None:
        if self.mode not in ("pi", "p"):
            raise ConfigError(f"wheel loop mode must be 'pi' or 'p', got {self.mode!r}")
        for name in ("kp", "ki", "window", "i_max", "v_min"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ConfigError(f"wheel loop `{name}` must be a finite number >= 0, got {v!r}")
        if self.window <= 0:
            raise ConfigError(f"wheel loop `window` must be positive [s], got {self.window!r}")


def loop_poles(gains: LoopGains, *, dt: float, delay: float, plant_gain: float) -> np.ndarray:
    r"""Closed-loop poles of one wheel's loop, sampled at ``dt`` [s] (the estimator period).

    Model (per wheel, small-signal, the feedforward removed: it does not change the poles): the wheel
    speed follows the command after ``delay`` [s] (command + pose latency, d = round(delay/dt) samples)
    with gain ``plant_gain`` g (true/commanded after the map's inverse gain, 1 when the map is exact);
    the measurement is the mean over the window, M = round(window/dt) samples:
    ``y_k = g/M Σ_{j=0}^{M−1} u_{k−d−j}``. Controller: ``u_k = kp e_k + I_k``, ``I_{k+1} = I_k + ki dt e_k``
    (``ki = 0`` for the P loop), ``e_k = −y_k`` for the poles. With ``A(z) = g/M Σ z^{−d−j}`` the loop
    is ``1 + C(z) A(z) = 0``, ``C(z) = kp + ki dt / (z − 1)``; multiplied out,
    ``(z − 1) z^{d+M−1} + (g/M)(kp (z − 1) + ki dt) Σ_j z^{M−1−j} = 0`` (PI) and
    ``z^{d+M−1} + (g/M) kp Σ_j z^{M−1−j} = 0`` (P). Stable iff every root is inside the unit circle.
    The P loop leaves a steady error: a relative gain error ε of the plant becomes ε/(1 + kp g) (it
    only divides it); the PI loop's integrator removes it.
    """
    d = int(round(delay / dt))
    M = max(1, int(round(gains.window / dt)))
    sum_z = np.ones(M)  # Σ_j z^{M-1-j}, highest power first
    if gains.mode == "pi":
        # (z - 1) z^{d+M-1} + (g/M)(kp z + (ki dt - kp)) Σ_j z^{M-1-j}
        lhs = np.polymul([1.0, -1.0], np.r_[1.0, np.zeros(d + M - 1)])
        rhs = plant_gain / M * np.polymul([gains.kp, gains.ki * dt - gains.kp], sum_z)
    else:
        # z^{d+M-1} + (g/M) kp Σ_j z^{M-1-j}
        lhs = np.r_[1.0, np.zeros(d + M - 1)]
        rhs = plant_gain / M * gains.kp * sum_z
    lhs = np.polyadd(lhs, rhs)
    return np.roots(lhs)


class WheelLoop:
    """One robot's PC-side wheel-speed loop (module docstring; design and poles: :func:`loop_poles`).

    Args:
        gains: the design.
        wheel_base: L [m] for the mocap speeds.
        delay: command + pose latency [s] (from the wheel map) to align reference and measurement.
    """

    def __init__(self, gains: LoopGains, *, wheel_base: float, delay: float) -> None:
        self.gains = gains
        self.wheel_base = float(wheel_base)
        self.delay = float(delay)
        self.reset()

    def reset(self) -> None:
        # (t, x, y, θ wrapped, cumulative forward travel [m], cumulative unwrapped heading [rad])
        self.poses: collections.deque[tuple[float, float, float, float, float, float]] = collections.deque()
        self.refs: collections.deque[tuple[float, float, float]] = collections.deque()  # (t, r_l, r_r)
        self.integral = [0.0, 0.0]
        self.error = [0.0, 0.0]
        self.measured: tuple[float, float] | None = None
        self.saturated = False

    def reference(self, t: float, ws: WheelSpeeds) -> None:
        """Record the wanted wheel speeds [m/s] commanded at driver time ``t`` [s]."""
        self.refs.append((t, ws.left, ws.right))
        horizon = t - self.gains.window - self.delay - 1.0
        while len(self.refs) > 1 and self.refs[1][0] < horizon:
            self.refs.popleft()

    def _ref_mean(self, t0: float, t1: float) -> tuple[float, float] | None:
        """Time average of the held reference over [t0, t1]."""
        if not self.refs or self.refs[0][0] > t0:
            return None
        acc = [0.0, 0.0]
        items = list(self.refs)
        for i, (t, rl, rr) in enumerate(items):
            t_next = items[i + 1][0] if i + 1 < len(items) else math.inf
            a, b = max(t, t0), min(t_next, t1)
            if b > a:
                acc[0] += rl * (b - a)
                acc[1] += rr * (b - a)
        span = t1 - t0
        return acc[0] / span, acc[1] / span

    def update(self, pose_time: float, pose: np.ndarray | None, dt: float) -> None:
        """A fresh pose sample (or ``None`` on a dropout): new measurement, error and integral (every Δ).

        The heading is unwrapped *per sample*: each step adds ``remainder(θ_k − θ_{k−1}, 2π)``, and the
        forward travel adds the step's displacement along its mid heading. Exact while the robot turns by
        less than π between two kept samples, i.e. ``|ω| < π / Δ`` for turn rate ω [rad/s] and sample
        spacing Δ [s] (the observation period; a dropout doubles Δ for that step); at the estimator's
        100 Hz that is 314 rad/s, above any Elisa-3 spin (2 × 0.6 m/s / 0.041 m ≈ 29 rad/s). One
        ``remainder`` over the whole window W (the earlier loop) aliased every ``|ω| > π / W``
        (2π rad/s at W = 0.5 s): the measured wheel speeds flipped sign on fast spins.
        """
        if pose is None:
            return
        if self.poses and pose_time <= self.poses[-1][0]:
            return
        th = float(pose[2])
        if self.poses:
            _, px, py, pth, s_prev, th_prev = self.poses[-1]
            step = math.remainder(th - pth, 2.0 * math.pi)
            mid = pth + 0.5 * step
            ds = (float(pose[0]) - px) * math.cos(mid) + (float(pose[1]) - py) * math.sin(mid)
            s_now, th_now = s_prev + ds, th_prev + step
        else:
            s_now, th_now = 0.0, th
        self.poses.append((pose_time, float(pose[0]), float(pose[1]), th, s_now, th_now))
        W = self.gains.window
        while len(self.poses) > 2 and self.poses[1][0] <= pose_time - W + 1e-9:
            self.poses.popleft()
        t0, _, _, _, s0, th0 = self.poses[0]
        span = pose_time - t0
        if span < 0.8 * W:
            return
        v = (s_now - s0) / span
        om = (th_now - th0) / span
        yl, yr = v - 0.5 * om * self.wheel_base, v + 0.5 * om * self.wheel_base
        # the wheels measured over [t0, pose_time] did what was commanded command_latency earlier (the
        # pose time already carries the pose-source age)
        ref = self._ref_mean(t0 - self.delay, pose_time - self.delay)
        if ref is None:
            return
        self.measured = (yl, yr)
        self.error = [ref[0] - yl, ref[1] - yr]
        if self.gains.mode == "pi" and not self.saturated:  # anti-windup: no integration while saturated
            lim, vmin = self.gains.i_max, self.gains.v_min
            for w in range(2):
                if abs(ref[w]) >= vmin:  # the relative error e/r̄: the trim is a gain, right in reverse too
                    step = self.gains.ki * dt * self.error[w] / ref[w]
                    self.integral[w] = min(lim, max(-lim, self.integral[w] + step))

    def correct(self, ws: WheelSpeeds) -> WheelSpeeds:
        """``r (1 + η) + kp·e`` per wheel (the trim η only in "pi" mode); zero stays zero (a stop is a stop)."""
        if ws.left == 0.0 and ws.right == 0.0:
            return ws
        kp = self.gains.kp
        return WheelSpeeds(ws.left * (1.0 + self.integral[0]) + kp * self.error[0],
                           ws.right * (1.0 + self.integral[1]) + kp * self.error[1])


# ------------------------------------------------------------------------------------ the wrapper
class CompensatedDriver(Driver):
    """Any driver behind per-robot wheel maps (and optionally a wheel loop); everything else passes through.

    Args:
        inner: the driver that talks to the robots (MuJoCo, lab, ...).
        maps: robot name → :class:`WheelMap` (each already checked for its robot/address); robots
            without one are commanded unchanged.
        speed_max: saturation of the commanded rim speed [m/s] (the tracker's ``wheel_speed_max``).
        wheel_base: L [m] (the wheel loop's mocap speeds).
        loop: wheel-loop design, or ``None`` for the map alone.
        dither: carry the quantization error (sigma-delta); ``False`` rounds each command alone.
        predict: latency-aware observations: each mapped robot's pose and odometry are moved forward, from
            the pose sample's time to now + the command latency, by the wheel speeds commanded over that
            span (the commands already on their way, as the map makes the wheels do them): what the
            next command will act on (a Smith predictor in the driver layer; :meth:`_predict`).

    Raises:
        ConfigError: a map for a robot the driver does not have, a map checked for another robot.
    """

    def __init__(self, inner: Driver, maps: Mapping[str, WheelMap], *, speed_max: float, wheel_base: float,
                 loop: LoopGains | None = None, dither: bool = True, predict: bool = False) -> None:
        unknown = sorted(set(maps) - set(inner.robot_names))
        if unknown:
            raise ConfigError(f"compensation preset for robot {unknown[0]!r}, which is not in this experiment "
                              f"(robots: {', '.join(inner.robot_names)})")
        for name, m in maps.items():
            m.check_for(name)
        if not (math.isfinite(speed_max) and speed_max > 0):
            raise ConfigError(f"compensation `speed_max` must be a positive speed [m/s], got {speed_max!r}")
        self.inner = inner
        self.maps = dict(maps)
        self.speed_max = float(speed_max)
        self.dither = dither
        self.robot_names = inner.robot_names
        self.observation_period = inner.observation_period
        self.command_period = inner.command_period
        self._state = {n: MapState() for n in self.maps}
        self.loops = {n: WheelLoop(loop, wheel_base=wheel_base, delay=m.command_latency)
                      for n, m in self.maps.items()} if loop is not None else {}
        self.wheel_base = float(wheel_base)
        self.predict = predict
        self._wanted: dict[str, collections.deque[tuple[float, float, float]]] = {n: collections.deque()
                                                                                  for n in self.maps}
        self.sent: dict[str, WheelSpeeds] = {}
        self._odo_reported: dict[str, np.ndarray] = {}
        self._odo: dict[str, np.ndarray] = {}

    def __getattr__(self, name: str) -> Any:  # driver-specific members (render, set_knobs, radio, ...)
        if name == "inner":
            raise AttributeError(name)
        return getattr(self.inner, name)

    def reset(self, *, poses: Mapping[str, tuple[float, float, float]], seed: int | None = None) -> Observation:
        for s in self._state.values():
            s.reset()
        for lp in self.loops.values():
            lp.reset()
        self.sent = {}
        self._odo_reported = {}
        self._odo = {}
        for h in self._wanted.values():
            h.clear()
        return self._feed(self.inner.reset(poses=poses, seed=seed))

    def _feed(self, obs: Observation) -> Observation:
        """Feed the wheel loops; return ``obs`` with each mapped robot's odometry and wheel speeds corrected."""
        for name, lp in self.loops.items():
            ro = obs.robots.get(name)
            if ro is not None:
                lp.update(ro.pose_time, ro.pose, self.observation_period)
        robots = dict(obs.robots)
        for name, m in self.maps.items():
            ro = robots.get(name)
            if ro is None:
                continue
            odo = self._odometry(name, m, np.asarray(ro.odometry, float))
            speeds = np.asarray(ro.wheel_speeds, float) * np.asarray(m.wheel_gain)
            pose = ro.pose
            if self.predict:
                ds, dn, dth = self._predict(name, m, ro.pose_time, obs.t)
                if pose is not None:
                    pose = _moved(np.asarray(pose, float), ds, dn, dth)
                dso, dno, dtho = self._predict(name, m, obs.t, obs.t)
                odo = _moved(odo, dso, dno, dtho)
            robots[name] = dataclasses.replace(ro, pose=pose, odometry=odo, wheel_speeds=speeds)
        return Observation(obs.t, robots)

    def reference_lead(self, name: str) -> float:
        """How far ahead of the driver's time robot ``name``'s observations are [s]: its fitted command
        latency with ``predict`` (the pose is moved to now + latency), else 0. The loop evaluates the
        tracker's reference that far ahead (``RobotStack.lead``): a Smith predictor compares the predicted
        state with the reference *at the predicted time*; against the reference at now the robot lags it by
        v × latency (measured: nominal robot + 40 ms latency, P1 margin −1.3 mm with the lag, +5.7 mm with
        the lead, as without latency +5.8 mm)."""
        m = self.maps.get(name)
        return float(m.command_latency) if (self.predict and m is not None) else 0.0

    def _predict(self, name: str, m: WheelMap, t_from: float, now: float) -> tuple[float, float, float]:
        """Body-frame motion (forward [m], left [m], heading [rad]) from ``t_from`` to ``now + latency`` [s]:
        the wheels at time τ do what was commanded at τ − latency (piecewise constant, exact arcs)."""
        L = m.command_latency
        hist = self._wanted[name]
        x = y = th = 0.0
        items = list(hist)
        for i, (t, vl, vr) in enumerate(items):
            a = max(t + L, t_from)
            b = min(items[i + 1][0] + L if i + 1 < len(items) else math.inf, now + L)
            if b <= a:
                continue
            dt = b - a
            v, om = 0.5 * (vl + vr), (vr - vl) / self.wheel_base
            dth = om * dt
            if abs(dth) < 1e-9:
                dx, dy = v * dt, 0.0
            else:
                dx, dy = v / om * math.sin(dth), v / om * (1.0 - math.cos(dth))
            c, s = math.cos(th), math.sin(th)
            x += c * dx - s * dy
            y += s * dx + c * dy
            th += dth
        return x, y, th

    def _odometry(self, name: str, m: WheelMap, reported: np.ndarray) -> np.ndarray:
        """Firmware odometry with each wheel's increment × its fitted gain (the firmware counts commanded
        rim travel: it sees neither the gain nor the radius error), re-integrated from the first report."""
        prev = self._odo_reported.get(name)
        if prev is None:
            self._odo_reported[name] = reported.copy()
            self._odo[name] = reported.copy()
            return reported.copy()
        L = self.wheel_base
        dth = math.remainder(float(reported[2] - prev[2]), 2.0 * math.pi)
        mid = float(prev[2]) + 0.5 * dth
        dc = float((reported[0] - prev[0]) * math.cos(mid) + (reported[1] - prev[1]) * math.sin(mid))
        dl, dr = dc - 0.5 * dth * L, dc + 0.5 * dth * L
        dl, dr = dl * m.wheel_gain[0], dr * m.wheel_gain[1]
        o = self._odo[name]
        dth2 = (dr - dl) / L
        mid2 = float(o[2]) + 0.5 * dth2
        dc2 = 0.5 * (dl + dr)
        o = np.array([o[0] + dc2 * math.cos(mid2), o[1] + dc2 * math.sin(mid2),
                      math.remainder(float(o[2]) + dth2, 2.0 * math.pi)])
        self._odo[name] = o
        self._odo_reported[name] = reported.copy()
        return o.copy()

    def observe(self) -> Observation:
        return self._feed(self.inner.observe())

    def command(self, wheel_speeds: Mapping[str, WheelSpeeds]) -> None:
        t = self.inner.time
        out: dict[str, WheelSpeeds] = {}
        for name, ws in wheel_speeds.items():
            m = self.maps.get(name)
            if m is None:
                out[name] = ws
                continue
            left, right = float(ws.left), float(ws.right)
            if not (math.isfinite(left) and math.isfinite(right)):
                raise ValueError(f"wheel speeds of robot {name!r} must be finite, got {ws!r}")
            lp = self.loops.get(name)
            want = ws
            if lp is not None:
                lp.reference(t, ws)
                want = lp.correct(ws)
            sent = map_wheels(m, want, self._state[name], speed_max=self.speed_max, dither=self.dither)
            hist = self._wanted[name]
            true_l, true_r = sent.left * m.wheel_gain[0], sent.right * m.wheel_gain[1]
            hist.append((t, true_l, true_r))  # what the wheels will do (the map's model), from t + latency
            while len(hist) > 1 and hist[1][0] < t - 1.0:
                hist.popleft()
            if lp is not None:
                raw = max(abs(want.left / m.wheel_gain[0]), abs(want.right / m.wheel_gain[1]))
                lp.saturated = raw > self.speed_max
            out[name] = sent
        self.sent.update(out)
        self.inner.command(out)

    def wait_until(self, t: float) -> None:
        self.inner.wait_until(t)

    @property
    def time(self) -> float:
        return self.inner.time

    def true_pose(self, name: str) -> np.ndarray | None:
        return self.inner.true_pose(name)

    @property
    def physics_period(self) -> float | None:
        return self.inner.physics_period

    def stop(self) -> None:
        self.inner.stop()

    def close(self) -> None:
        self.inner.close()


def _moved(pose: np.ndarray, dx: float, dy: float, dth: float) -> np.ndarray:
    """``pose`` (x, y, θ) moved by a body-frame displacement (forward dx, left dy [m], turn dth [rad])."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return np.array([pose[0] + c * dx - s * dy, pose[1] + s * dx + c * dy,
                     math.remainder(float(pose[2]) + dth, 2.0 * math.pi)])


def wrap_with_compensation(inner: Driver, paths: Sequence[str], *, wheel_loop: str, speed_max: float,
                           wheel_base: float, addresses: Mapping[str, int] | None = None,
                           base_dir: str | Path | None = None, predict: bool = False) -> Driver:
    """``inner`` behind the compensation presets at ``paths`` (each names its robot), or ``inner`` unchanged
    when ``paths`` is empty and ``wheel_loop`` is "off".

    ``wheel_loop``: "off", "pi" or "p" (needs presets: the loop's feedforward is the map).
    ``predict``: latency-aware observations (needs presets: the latency is the map's).
    ``addresses``: robot → radio address (lab), checked against each preset's; given (the lab), a preset
    without an ``address`` is refused for a robot that has one (it was not calibrated on that robot).

    Raises:
        ConfigError: two presets for one robot, a wheel loop or prediction without presets, a preset without
            an address for a lab robot, any refusal of :func:`load_wheel_map` / :class:`CompensatedDriver`.
    """
    if wheel_loop not in ("off", "pi", "p"):
        raise ConfigError(f"`wheel_loop` must be 'off', 'pi' or 'p', got {wheel_loop!r}")
    if not paths:
        if wheel_loop != "off":
            raise ConfigError(f"`wheel_loop` = {wheel_loop!r} needs compensation presets (its feedforward is the "
                              "calibrated wheel map); name them in `compensation`")
        if predict:
            raise ConfigError("`compensation_predict` = true needs compensation presets (the prediction uses each "
                              "robot's fitted command latency and wheel gains); name them in `compensation`")
        return inner
    maps: dict[str, WheelMap] = {}
    for p in paths:
        path = Path(p)
        if base_dir is not None and not path.is_absolute():
            path = Path(base_dir) / path
        m = load_wheel_map(path)
        if m.robot in maps:
            raise ConfigError(f"two compensation presets for robot {m.robot!r} (the second: {p})")
        addr = (addresses or {}).get(m.robot)
        if addr is not None and m.address is None:
            raise ConfigError(f"{p}: compensation preset of robot {m.robot!r} has no `address`, refused for the lab "
                              f"robot at address {addr} (a lab robot takes only a map calibrated on it: "
                              "`hiercon calibrate --manoeuvre FILE --driver lab` writes its address)")
        try:
            m.check_for(m.robot, addr)
        except ConfigError as exc:
            raise ConfigError(f"{p}: {exc}") from exc
        maps[m.robot] = m
    loop = None if wheel_loop == "off" else (LoopGains() if wheel_loop == "pi" else LoopGains(mode="p", kp=1.0))
    return CompensatedDriver(inner, maps, speed_max=speed_max, wheel_base=wheel_base, loop=loop, predict=predict)
