"""Wheel-level tuning: batched speed-step responses with ``mujoco.rollout``.

A wheel speed-step sweep asks, for many knob / speed-loop-gain values at once, how the Elisa-3's wheels
answer a set-point step. Each point is an open-loop problem: the firmware chain of
:mod:`hiercon_mj.drivers.mujoco` (radio byte → command tick → latency → deadband → gain → top speed) turns
the step into a per-point control sequence, known in advance, so all points roll out in one
``mujoco.rollout.rollout`` call (one MjModel per point when the speed-loop gain ``kv`` varies, threads
over the batch). :func:`step_responses_loop` is the per-point Python ``mj_step`` loop the rollout is
checked against (same states, bit for bit) and timed against (``hiercon_mj.bench.rollout``).

The speed loop's anti-windup clamp of the driver acts on radio ticks only when a wheel is blocked or
saturated, which a free step response below top speed never is; with it the rollout and the driver agree
(tested).
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Sequence
from typing import Any

import mujoco
import numpy as np

from hiercon_mj.config import field


@dataclasses.dataclass(frozen=True)
class StepPoint:
    """One point of a wheel step sweep (the knobs of :class:`~hiercon_mj.sim.RobotKnobs` that act on
    the wheels, plus the speed loop gain)."""

    wheel_gain: tuple[float, float] = field((1.0, 1.0), unit="-", doc="true / set-point wheel speed per wheel [-]")
    deadband: float = field(0.0, unit="m/s", doc="firmware deadband [m/s]")
    command_latency: float = field(0.0, unit="s", doc="delay of the command [s] (whole physics steps)")
    kv: float | None = field(None, unit="N m s/rad", doc="speed servo gain [N m s/rad]; None = the MJCF value")


@dataclasses.dataclass
class StepResponses:
    """Rim speeds of both wheels after a step, per point.

    Attributes:
        t: ``(nstep,)`` time after the step command [s] (the command is sent at t = 0).
        speeds: ``(nbatch, nstep, 2)`` true rim speeds (left, right) [m/s].
        setpoint: ``(2,)`` commanded wheel speeds [m/s].
    """

    t: np.ndarray
    speeds: np.ndarray
    setpoint: np.ndarray

    def metrics(self) -> list[dict[str, float]]:
        """Per point and wheel: steady-state ratio (final speed / set-point), onset delay [s] (first time
        above 10 % of the final value), 10–90 % rise time [s]."""
        out = []
        for b in range(self.speeds.shape[0]):
            row: dict[str, float] = {}
            for w, side in enumerate(("left", "right")):
                s = self.speeds[b, :, w]
                final = float(np.mean(s[-max(1, len(s) // 10):]))
                sp = float(self.setpoint[w])
                row[f"{side}_ratio"] = final / sp if sp else math.nan
                if abs(final) > 1e-9:
                    f = s / final
                    i10 = int(np.argmax(f >= 0.1)) if np.any(f >= 0.1) else -1
                    i90 = int(np.argmax(f >= 0.9)) if np.any(f >= 0.9) else -1
                    row[f"{side}_onset_s"] = float(self.t[i10]) if i10 >= 0 else math.nan
                    row[f"{side}_rise_s"] = float(self.t[i90] - self.t[i10]) if min(i10, i90) >= 0 else math.nan
                else:
                    row[f"{side}_onset_s"] = math.nan
                    row[f"{side}_rise_s"] = math.nan
            out.append(row)
        return out


class WheelStepSweep:
    """Batched wheel step responses of one Elisa-3 (alone on the floor).

    Args:
        model_path: robot MJCF (None: the packaged model).
        timestep: physics step [s]; command_period: radio period [s] (commands act on its ticks).

    Raises:
        RateError: ``command_period`` not a whole multiple of ``timestep``.
    """

    def __init__(self, *, model_path: str | None = None, timestep: float = 0.001, command_period: float = 0.01) -> None:
        from hiercon_mj.drivers.mujoco import MujocoDriver
        from hiercon_mj.planning.workspace import grid_workspace
        from hiercon_mj.sim import SimConfig

        sim = SimConfig(timestep=timestep, command_period=command_period, observation_period=command_period,
                        model_path=model_path)
        self._driver = MujocoDriver(grid_workspace(1, 1), ["elisa1"], sim=sim)
        self.driver = self._driver
        m = self._driver.model
        self.model = m
        self.timestep = float(timestep)
        self.command_period = float(command_period)
        name = "elisa1"
        self.act = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, f"{name}/{s}_p") for s in ("left", "right")]
        joints = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"{name}/wheel_{s}") for s in ("left", "right")]
        self.wheel_dof = [int(m.jnt_dofadr[j]) for j in joints]
        geoms = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"{name}/wheel_{s}_contact") for s in ("left", "right")]
        self.radius = np.array([m.geom_size[g, 0] for g in geoms])
        self.wmax = np.array([m.actuator_ctrlrange[a, 1] for a in self.act])
        self._driver.reset(poses={name: (0.125, 0.125, 0.0)}, seed=0)
        self._spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        self.initial_state = np.empty(mujoco.mj_stateSize(m, self._spec))
        mujoco.mj_getState(m, self._driver.data, self.initial_state, self._spec)
        self._qvel0 = 1 + m.nq  # FULLPHYSICS layout: time, qpos, qvel, act, ...

    def controls(self, points: Sequence[StepPoint], setpoint: tuple[float, float], duration: float) -> np.ndarray:
        """``(nbatch, nstep, nu)`` open-loop controls [rad/s] of a step to ``setpoint`` [m/s] at t = 0.

        The firmware chain per point: radio byte (5 mm/s), deadband, set-point / r_nominal, applied from
        the first command tick at or after t = 0 plus the latency, times the gain, clipped to top speed.

        Raises:
            ValueError: ``duration`` not positive; a latency not a whole number of physics steps.
        """
        from hiercon_mj.sim import quantize_speed

        if not duration > 0:
            raise ValueError(f"`duration` must be positive [s], got {duration!r}")
        nstep = int(round(duration / self.timestep))
        nu = self.model.nu
        u = np.zeros((len(points), nstep, nu))
        vq = quantize_speed(np.asarray(setpoint, float))
        for b, p in enumerate(points):
            lat = p.command_latency / self.timestep
            if abs(lat - round(lat)) > 1e-6:
                raise ValueError(f"`command_latency` {p.command_latency!r} s is not a whole number of physics steps")
            v = np.where(np.abs(vq) < p.deadband, 0.0, vq)
            omega = np.clip(np.asarray(p.wheel_gain) * v / self.radius, -self.wmax, self.wmax)
            k0 = int(round(lat))  # the step is sent on the tick at t = 0
            if k0 < nstep:
                u[b, k0:, self.act[0]] = omega[0]
                u[b, k0:, self.act[1]] = omega[1]
        return u

    def _models(self, points: Sequence[StepPoint]) -> list[mujoco.MjModel]:
        out = []
        for p in points:
            if p.kv is None:
                out.append(self.model)
                continue
            if not (isinstance(p.kv, int | float) and p.kv > 0):
                raise ValueError(f"`kv` must be a positive gain [N m s/rad], got {p.kv!r}")
            m = copy.deepcopy(self.model)
            for a in self.act:
                m.actuator_gainprm[a, 0] = p.kv
                m.actuator_biasprm[a, 2] = -p.kv
            out.append(m)
        return out

    def _result(self, states: np.ndarray, setpoint: tuple[float, float]) -> StepResponses:
        qv = states[:, :, self._qvel0 + np.array(self.wheel_dof)]
        nstep = states.shape[1]
        t = (np.arange(nstep) + 1) * self.timestep
        return StepResponses(t, qv * self.radius, np.asarray(setpoint, float))

    def rollout(self, points: Sequence[StepPoint], *, setpoint: tuple[float, float] = (0.1, 0.1),
                duration: float = 0.1, nthread: int = 1) -> StepResponses:
        """All points in one ``mujoco.rollout`` call with ``nthread`` threads."""
        from mujoco import rollout

        if not (isinstance(nthread, int) and nthread >= 1):
            raise ValueError(f"`nthread` must be an integer >= 1, got {nthread!r}")
        u = self.controls(points, setpoint, duration)
        models = self._models(points)
        datas = [mujoco.MjData(self.model) for _ in range(nthread)]
        state, _ = rollout.rollout(models, datas, self.initial_state[None, :], u)
        return self._result(state, setpoint)

    def loop(self, points: Sequence[StepPoint], *, setpoint: tuple[float, float] = (0.1, 0.1),
             duration: float = 0.1) -> StepResponses:
        """The same responses by a Python loop of ``mj_step`` per point and step (the reference)."""
        u = self.controls(points, setpoint, duration)
        models = self._models(points)
        nb, nstep, _ = u.shape
        nstate = len(self.initial_state)
        states = np.empty((nb, nstep, nstate))
        for b in range(nb):
            m = models[b]
            d = mujoco.MjData(m)
            mujoco.mj_setState(m, d, self.initial_state, self._spec)
            for k in range(nstep):
                d.ctrl[:] = u[b, k]
                mujoco.mj_step(m, d)
                mujoco.mj_getState(m, d, states[b, k], self._spec)
        return self._result(states, setpoint)

    def close(self) -> None:
        self._driver.close()


def default_points(n: int) -> list[StepPoint]:
    """``n`` sweep points: wheel asymmetry 0–20 %, latency 0–40 ms, servo gain ×0.5–×2 (a grid walk)."""
    pts = []
    kv0 = 9e-5
    for i in range(n):
        a = 0.2 * (i % 5) / 4
        lat = 0.01 * ((i // 5) % 5)
        kv = kv0 * (0.5 * 4 ** (((i // 25) % 3) / 2))
        pts.append(StepPoint(wheel_gain=(1.0 - a, 1.0), command_latency=lat, kv=kv))
    return pts


#: Keys a ``kind = "wheel_step"`` sweep may vary (``knobs.*`` as in :mod:`hiercon_mj.experiments.points`,
#: plus ``servo.kv``, the speed servo gain [N m s/rad]).
STEP_KEYS: tuple[str, ...] = (
    "knobs.asymmetry", "knobs.wheel_gain", "knobs.wheel_gain_left", "knobs.wheel_gain_right", "knobs.deadband",
    "knobs.command_latency", "servo.kv",
)


def step_point(overrides: dict[str, Any]) -> StepPoint:
    """The :class:`StepPoint` of a sweep point's overrides (keys from :data:`STEP_KEYS`).

    Raises:
        ConfigError: an unknown key or a bad value (named).
    """
    from hiercon_mj.errors import ConfigError
    from hiercon_mj.experiments.points import KNOB_PREFIX, apply_knob_overrides
    from hiercon_mj.sim import RobotKnobs

    bad = sorted(set(overrides) - set(STEP_KEYS))
    if bad:
        raise ConfigError(f"wheel step key {bad[0]!r} is not one of {', '.join(STEP_KEYS)}")
    knob_o = {k[len(KNOB_PREFIX):]: v for k, v in overrides.items() if k.startswith(KNOB_PREFIX)}
    k = apply_knob_overrides(RobotKnobs(), knob_o)
    kv = overrides.get("servo.kv")
    if kv is not None and not (isinstance(kv, int | float) and not isinstance(kv, bool) and kv > 0):
        raise ConfigError(f"wheel step key `servo.kv` must be a positive gain [N m s/rad], got {kv!r}")
    return StepPoint(wheel_gain=k.wheel_gain, deadband=k.deadband, command_latency=k.command_latency,
                     kv=None if kv is None else float(kv))


def run_step_points(tasks: Sequence[Any], defn: Any) -> list[dict[str, Any]]:
    """Rows of a ``wheel_step`` sweep: every task's step response in one rollout call.

    Row columns: ``point``, ``seed``, ``status``, ``param.*``, and per wheel ``step.<side>_ratio`` (steady
    speed / set-point), ``step.<side>_onset_s``, ``step.<side>_rise_s``, plus ``step.heading_rate``
    [rad/s] (the steady turn rate the wheel mismatch causes on a straight-line command).
    """
    import time

    from hiercon_mj.experiments.points import _cell

    step = dict(defn.step)
    setpoint = (float(step.get("left", 0.1)), float(step.get("right", 0.1)))
    duration = float(step.get("duration", 0.2))
    threads = int(step.get("threads", 1))
    t0 = time.perf_counter()
    sweep = WheelStepSweep()
    try:
        pts = [step_point({**defn.fixed, **t.params}) for t in tasks]
        res = sweep.rollout(pts, setpoint=setpoint, duration=duration, nthread=threads)
        base = sweep.driver.wheel_base
    finally:
        sweep.close()
    wall = (time.perf_counter() - t0) / max(1, len(tasks))
    rows = []
    for t, m, s in zip(tasks, res.metrics(), res.speeds, strict=True):
        tail = s[-max(1, s.shape[0] // 10):].mean(axis=0)
        row: dict[str, Any] = {"point": t.key, "seed": t.seed, "status": "ok", "error": ""}
        row.update({f"param.{k}": _cell(v) for k, v in t.params.items()})
        row.update({f"step.{k}": v for k, v in m.items()})
        row["step.heading_rate"] = float((tail[1] - tail[0]) / base)
        row["point_wall_s"] = wall
        rows.append(row)
    return rows
