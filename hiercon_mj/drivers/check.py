"""``check_driver``: does an object behave as the :class:`~hiercon_mj.drivers.base.Driver` interface says?

In the spirit of Gymnasium's ``check_env``: call it on a fresh driver (not yet reset) before using it under
the hierarchy; it raises :class:`DriverCheckError` with a message naming the driver, the member and the
values at the first thing that is wrong, and returns the list of checks that passed::

    from hiercon_mj.drivers.check import check_driver

    check_driver(MyDriver(["r1", "r2"]), poses={"r1": (0.3, 0.3, 0.0), "r2": (0.7, 0.6, 1.57)})

What is checked (see the :mod:`~hiercon_mj.drivers.base` docstring for the conventions):

* attributes: ``robot_names`` (non-empty, unique strings), ``observation_period`` / ``command_period``
  (positive seconds), ``physics_period`` (``None`` or positive, and the observation period a whole multiple
  of it), ``time`` (a float);
* ``reset(poses=, seed=)``: returns an :class:`Observation` at ``t = 0`` with every robot, in order; poses
  within ``pose_tol`` of the requested ones, odometry equal to them, wheels at rest;
* observations: ``pose`` ``None`` or a finite ``(3,)`` array with θ in (-π, π], ``pose_time <= t``,
  finite ``(3,)`` odometry, ``(2,)`` wheel speeds, ``health`` with bool ``"link"`` and ``"pose"``,
  ``battery`` ``None`` or in [0, 1];
* ``observe()`` never advances time; ``wait_until(t)`` lands on ``t`` (within ``time_tol``) or, between
  ticks, at or after it; an earlier ``t`` is a no-op; time never runs backwards;
* ``command``: an unknown robot is a ``KeyError``, a NaN speed a ``ValueError``; robots left out keep their
  command; both wheels at ``speed`` move a robot ``speed`` m/s along its heading (within ``rel_tol``),
  opposite wheel speeds turn it counter-clockwise; ``stop()`` stops every robot;
* ``true_pose(name)``: ``None`` for every robot, or a finite ``(3,)`` array for every robot;
* ``seed``: the same seed and commands give bit-identical observations (``deterministic=True``);
* ``close()`` is idempotent and the context manager returns the driver and closes it.

Motion checks command the robots (``motion=False`` skips them, e.g. on a crowded lab floor).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from hiercon_mj.drivers.base import Driver, Observation, RobotObservation
from hiercon_mj.errors import DriverError
from hiercon_mj.wheels import WheelSpeeds

__all__ = ["DriverCheckError", "check_driver", "check_observation"]

Pose = tuple[float, float, float]


class DriverCheckError(DriverError):
    """A driver does not meet the :class:`Driver` contract (the message says which part and how)."""


def _fail(driver: object, message: str) -> DriverCheckError:
    return DriverCheckError(f"check_driver({type(driver).__name__}): {message}")


def check_observation(obs: object, names: Sequence[str], *, driver: object = None) -> Observation:
    """Check one observation's types and shapes against ``names``; returns it.

    Raises:
        DriverCheckError: the first field that is wrong (robot and field named).
    """
    who = driver if driver is not None else obs
    if not isinstance(obs, Observation):
        raise _fail(who, f"an observation must be an Observation, got {type(obs).__name__}")
    if not isinstance(obs.t, float) or not math.isfinite(obs.t):
        raise _fail(who, f"Observation.t must be a finite float [s], got {obs.t!r}")
    if list(obs.robots) != list(names):
        raise _fail(who, f"Observation.robots must list {list(names)} in that order, got {list(obs.robots)}")
    for name, r in obs.robots.items():
        _check_robot(who, name, r, obs.t)
    return obs


def _array(who: object, value: object, shape: tuple[int, ...], what: str) -> np.ndarray:
    if not isinstance(value, np.ndarray):
        raise _fail(who, f"{what} must be a numpy array of shape {shape}, got {type(value).__name__}")
    if value.shape != shape:
        raise _fail(who, f"{what} must have shape {shape}, got {value.shape}")
    if not np.isfinite(value).all():
        raise _fail(who, f"{what} must be finite, got {value}")
    return value


def _check_robot(who: object, name: str, r: object, t: float) -> None:
    if not isinstance(r, RobotObservation):
        raise _fail(who, f"robots[{name!r}] must be a RobotObservation, got {type(r).__name__}")
    if r.pose is not None:
        pose = _array(who, r.pose, (3,), f"robots[{name!r}].pose")
        if not -math.pi < pose[2] <= math.pi:
            raise _fail(who, f"robots[{name!r}].pose heading must be in (-pi, pi], got {pose[2]!r}")
    if not isinstance(r.pose_time, float) or r.pose_time > t + 1e-12:
        raise _fail(who, f"robots[{name!r}].pose_time must be a float <= t = {t!r}, got {r.pose_time!r}")
    _array(who, r.odometry, (3,), f"robots[{name!r}].odometry")
    _array(who, r.wheel_speeds, (2,), f"robots[{name!r}].wheel_speeds")
    if not isinstance(r.health, Mapping):
        raise _fail(who, f"robots[{name!r}].health must be a mapping of flags, got {type(r.health).__name__}")
    for flag in ("link", "pose"):
        if not isinstance(r.health.get(flag), bool):
            raise _fail(who, f"robots[{name!r}].health[{flag!r}] must be a bool, got {r.health.get(flag)!r}")
    if r.battery is not None and not (isinstance(r.battery, float | int) and 0.0 <= r.battery <= 1.0):
        raise _fail(who, f"robots[{name!r}].battery must be None or in [0, 1], got {r.battery!r}")


def _default_poses(names: Sequence[str]) -> dict[str, Pose]:
    """One robot per 0.25 m cell along the first row of a grid, facing +x."""
    return {n: (0.125 + 0.25 * i, 0.125, 0.0) for i, n in enumerate(names)}


def check_driver(driver: Driver, *, poses: Mapping[str, Pose] | None = None, seed: int = 0,
                 pose_tol: float = 0.01, time_tol: float = 1e-9, settle: float = 0.3, rel_tol: float = 0.1,
                 speed: float = 0.1, motion: bool = True, deterministic: bool = True) -> list[str]:
    """Check that ``driver`` (fresh, not yet reset) follows the :class:`Driver` contract; it is closed after.

    Args:
        driver: the driver under test.
        poses: robot → (x [m], y [m], θ [rad]) reset poses (default: 0.25 m apart along y = 0.125, facing +x).
        seed: the reset seed.
        pose_tol: how far the first observed pose may be from the reset pose [m, rad].
        time_tol: how far ``time`` may be from a requested time after ``wait_until`` [s].
        settle: time [s] a command needs to take full effect (latency + speed loop).
        rel_tol: relative tolerance of distances and turn rates against the unicycle prediction.
        speed: wheel speed [m/s] of the motion checks.
        motion: whether to run the checks that move the robots.
        deterministic: whether to require bit-identical observations for the same seed.

    Returns:
        The names of the checks that passed, in order.

    Raises:
        DriverCheckError: the first violation, naming the driver, the member and the values.
    """
    passed: list[str] = []
    names = _check_attributes(driver)
    passed.append("attributes")
    poses = dict(poses) if poses is not None else _default_poses(names)
    if set(poses) != set(names):
        raise ValueError(f"`poses` must give a pose for each of {list(names)}, got {sorted(poses)}")
    try:
        _check_reset(driver, names, poses, seed, pose_tol)
        passed.append("reset")
        _check_optional(driver, names)
        passed.append("optional members")
        _check_time(driver, names, time_tol)
        passed.append("time")
        _check_command_errors(driver, names)
        passed.append("command errors")
        if motion:
            _check_motion(driver, names, poses, seed, settle, rel_tol, speed)
            passed.append("motion")
        if deterministic:
            _check_deterministic(driver, names, poses, seed, speed)
            passed.append("determinism")
    finally:
        _close_quietly(driver)
    _check_close(driver)
    passed.append("close")
    return passed


def _check_attributes(driver: Any) -> tuple[str, ...]:
    for member in ("reset", "observe", "command", "wait_until", "close", "stop", "true_pose"):
        if not callable(getattr(driver, member, None)):
            raise _fail(driver, f"missing method `{member}` (subclass hiercon_mj.drivers.base.Driver)")
    names = getattr(driver, "robot_names", None)
    if not isinstance(names, Sequence) or isinstance(names, str) or not names:
        raise _fail(driver, f"`robot_names` must be a non-empty sequence of names, got {names!r}")
    if not all(isinstance(n, str) and n for n in names) or len(set(names)) != len(names):
        raise _fail(driver, f"`robot_names` must be unique non-empty strings, got {list(names)}")
    for attr in ("observation_period", "command_period"):
        v = getattr(driver, attr, None)
        if not (isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) and v > 0):
            raise _fail(driver, f"`{attr}` must be a positive number of seconds, got {v!r}")
    phys = getattr(driver, "physics_period", None)
    if phys is not None:
        if not (isinstance(phys, int | float) and not isinstance(phys, bool) and math.isfinite(phys) and phys > 0):
            raise _fail(driver, f"`physics_period` must be None or a positive number of seconds, got {phys!r}")
        ratio = driver.observation_period / phys
        if abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio) or round(ratio) < 1:
            raise _fail(driver, f"`observation_period` = {driver.observation_period!r} s is not a whole multiple "
                                f"of `physics_period` = {phys!r} s")
    return tuple(names)


def _check_reset(driver: Any, names: tuple[str, ...], poses: Mapping[str, Pose], seed: int,
                 pose_tol: float) -> None:
    obs = check_observation(driver.reset(poses=poses, seed=seed), names, driver=driver)
    if obs.t != 0.0 or driver.time != 0.0:
        raise _fail(driver, f"after reset() time must be 0.0, got Observation.t = {obs.t!r}, time = {driver.time!r}")
    if not isinstance(driver.time, float):
        raise _fail(driver, f"`time` must be a float, got {type(driver.time).__name__}")
    for n in names:
        r = obs.robots[n]
        want = np.asarray(poses[n], dtype=float)
        if r.pose is not None:
            err = np.abs(r.pose - want)
            err[2] = abs(math.remainder(r.pose[2] - want[2], 2 * math.pi))
            if err.max() > pose_tol:
                raise _fail(driver, f"after reset() robot {n!r} is observed at {r.pose.tolist()}, "
                                    f"not within {pose_tol} of the reset pose {want.tolist()}")
        d = np.abs(r.odometry - want)
        d[2] = abs(math.remainder(r.odometry[2] - want[2], 2 * math.pi))
        if d.max() > 1e-9:
            raise _fail(driver, f"after reset() robot {n!r}'s odometry must start at the reset pose {want.tolist()}, "
                                f"got {r.odometry.tolist()}")
        if np.abs(r.wheel_speeds).max() > 1e-3:
            raise _fail(driver, f"after reset() robot {n!r} must be at rest, wheel speeds {r.wheel_speeds.tolist()}")
    again = check_observation(driver.observe(), names, driver=driver)
    if again.t != 0.0 or driver.time != 0.0:
        raise _fail(driver, f"observe() must not advance time: t went from 0.0 to {again.t!r} (time {driver.time!r})")


def _check_optional(driver: Any, names: tuple[str, ...]) -> None:
    truths = [driver.true_pose(n) for n in names]
    if any(t is None for t in truths) and not all(t is None for t in truths):
        raise _fail(driver, "true_pose() must return None for every robot or an array for every robot, got "
                            f"{['None' if t is None else 'array' for t in truths]} for {list(names)}")
    for n, t in zip(names, truths, strict=True):
        if t is not None:
            _array(driver, np.asarray(t) if not isinstance(t, np.ndarray) else t, (3,), f"true_pose({n!r})")
    if truths[0] is not None:
        try:
            driver.true_pose("\0no-such-robot")
        except KeyError:
            pass
        else:
            raise _fail(driver, "true_pose() of an unknown robot name must raise KeyError")


def _check_time(driver: Any, names: tuple[str, ...], time_tol: float) -> None:
    k = float(driver.observation_period)
    last = driver.time
    for t in (k, 5 * k, 5.5 * k, 20 * k):
        driver.wait_until(t)
        now = driver.time
        if now < t - time_tol:
            raise _fail(driver, f"wait_until({t!r}) must reach t; time is {now!r}")
        if float(t / k).is_integer() and abs(now - t) > time_tol:
            raise _fail(driver, f"wait_until({t!r}) on an observation tick must land on it (within {time_tol} s); "
                                f"time is {now!r}")
        if now < last:
            raise _fail(driver, f"time ran backwards: {last!r} then {now!r}")
        obs = check_observation(driver.observe(), names, driver=driver)
        if obs.t > now + time_tol:
            raise _fail(driver, f"observe().t = {obs.t!r} is later than time = {now!r}")
        last = now
    driver.wait_until(last / 2)
    if driver.time != last:
        raise _fail(driver, f"wait_until({last / 2!r}) (in the past) must be a no-op; time went from {last!r} "
                            f"to {driver.time!r}")


def _check_command_errors(driver: Any, names: tuple[str, ...]) -> None:
    try:
        driver.command({"\0no-such-robot": WheelSpeeds(0.0, 0.0)})
    except KeyError:
        pass
    else:
        raise _fail(driver, "command() with an unknown robot name must raise KeyError")
    try:
        driver.command({names[0]: WheelSpeeds(float("nan"), 0.0)})
    except ValueError:
        pass
    else:
        raise _fail(driver, "command() with a NaN wheel speed must raise ValueError")
    if driver.command({}) is not None:
        raise _fail(driver, "command() must return None")


def _run_for(driver: Any, dt: float) -> Observation:
    driver.wait_until(driver.time + dt)
    return driver.observe()


def _check_motion(driver: Any, names: tuple[str, ...], poses: Mapping[str, Pose], seed: int, settle: float,
                  rel_tol: float, speed: float) -> None:
    driver.reset(poses=poses, seed=seed)
    first, rest = names[0], names[1:]
    driver.command({n: WheelSpeeds(speed, speed) for n in names})
    start = _run_for(driver, settle)
    end = _run_for(driver, 1.0)
    for n in names:
        a, b = start.robots[n].pose, end.robots[n].pose
        if a is None or b is None:
            raise _fail(driver, f"robot {n!r} has no pose during the motion check (pose source lost)")
        th = poses[n][2]
        d = b[:2] - a[:2]
        along = float(np.dot(d, (math.cos(th), math.sin(th))))
        if abs(along - speed) > rel_tol * speed:
            raise _fail(driver, f"both wheels at {speed} m/s for 1 s must move robot {n!r} {speed} m along its "
                                f"heading (within {rel_tol:.0%}); it moved {along:.4g} m")
        ws = end.robots[n].wheel_speeds
        if np.abs(ws - speed).max() > rel_tol * speed:
            raise _fail(driver, f"robot {n!r} measures wheel speeds {ws.tolist()} while commanded {speed} m/s")
    # robots left out of a command keep theirs; opposite wheel speeds turn counter-clockwise
    driver.command({first: WheelSpeeds(-speed / 2, speed / 2)})
    a = _run_for(driver, settle).robots
    b = _run_for(driver, 0.5).robots
    turn = math.remainder(b[first].pose[2] - a[first].pose[2], 2 * math.pi)
    if not turn > 0:
        raise _fail(driver, f"wheel speeds (left {-speed / 2}, right {speed / 2}) must turn robot {first!r} "
                            f"counter-clockwise (positive dθ); dθ = {turn:.4g} rad")
    for n in rest:
        if np.abs(b[n].wheel_speeds - speed).max() > rel_tol * speed:
            raise _fail(driver, f"robot {n!r} was left out of a command and must keep {speed} m/s; it measures "
                                f"{b[n].wheel_speeds.tolist()}")
    driver.stop()
    a = _run_for(driver, settle).robots
    b = _run_for(driver, 0.5).robots
    for n in names:
        moved = float(np.linalg.norm(b[n].pose[:2] - a[n].pose[:2]))
        if moved > 1e-3 or np.abs(b[n].wheel_speeds).max() > 1e-3:
            raise _fail(driver, f"after stop() robot {n!r} must stand still; it moved {moved:.3g} m in 0.5 s with "
                                f"wheel speeds {b[n].wheel_speeds.tolist()}")


def _check_deterministic(driver: Any, names: tuple[str, ...], poses: Mapping[str, Pose], seed: int,
                         speed: float) -> None:
    def run() -> list[np.ndarray]:
        driver.reset(poses=poses, seed=seed)
        out: list[np.ndarray] = []
        dt = float(driver.command_period)
        for k in range(1, 21):
            driver.command({n: WheelSpeeds(speed * (1 + 0.02 * k), speed * (0.5 + i)) for i, n in enumerate(names)})
            driver.wait_until(k * dt)
            for r in driver.observe().robots.values():
                out += [r.odometry.copy(), r.wheel_speeds.copy()] + ([r.pose.copy()] if r.pose is not None else [])
        return out

    a, b = run(), run()
    if len(a) != len(b) or not all(np.array_equal(x, y) for x, y in zip(a, b, strict=True)):
        raise _fail(driver, f"two episodes with seed {seed} and the same commands gave different observations "
                            "(reset(seed=...) must seed every random process)")


def _close_quietly(driver: Any) -> None:
    close: Callable[[], object] | None = getattr(driver, "close", None)
    if close is not None:
        close()


def _check_close(driver: Any) -> None:
    try:
        driver.close()  # a second close: idempotent
    except Exception as exc:
        raise _fail(driver, f"close() must be idempotent; a second call raised {exc!r}") from exc
    enter = getattr(driver, "__enter__", None)
    if enter is None or enter() is not driver:
        raise _fail(driver, "`with driver as d:` must give the driver itself (Driver.__enter__ returns self)")
