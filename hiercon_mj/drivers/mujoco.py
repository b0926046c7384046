"""MuJoCo face of the :class:`~hiercon_mj.drivers.base.Driver`: N Elisa-3 robots in one arena.

The command path mirrors the real robot (see :mod:`hiercon_mj.sim.knobs` for every knob)::

    command(v) → radio byte (5 mm/s, ±127; sent on the next command tick) → command_latency →
    firmware deadband → ω_set = v / r_nominal → motor gain, noise, top speed → ctrl of the speed loop
    (a MuJoCo velocity actuator per wheel, see models/elisa3.xml) → wheels on the floor

Observations: the pose source (the arena's ``framepos``/``framequat`` sensors, like mocap) is sampled
every ``observation_period`` with noise, dropouts and latency; MuJoCo evaluates sensors at the start of a
step, so a sample is one physics step old on top of ``pose_latency`` (``pose_time`` says so exactly).
Odometry is integrated on each sample the way the firmware does it, from the measured wheel
increments; measured wheel speeds are the back-EMF view of the wheel joints.

Speed: all processing (radio, latency, noise, odometry, pose samples) happens on command and
observation ticks only, as per-robot scalar arithmetic on Python floats (faster than NumPy for a few
robots; the noise is still drawn in one NumPy call per tick, so the random streams are unchanged); between
ticks the physics runs in one ``mujoco.mj_step(model, data, nstep)`` call. ``hiercon bench physics`` and
``hiercon bench fullstack`` measure the overhead.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Mapping, Sequence

import mujoco
import numpy as np
from dm_control import mjcf

from hiercon_mj.drivers.base import Driver, Observation, RobotObservation, WheelSpeeds, check_rates
from hiercon_mj.errors import ConfigError, DriverError, RateError
from hiercon_mj.planning.workspace import Workspace
from hiercon_mj.sim.arena import build_arena, check_robot_names, default_poses
from hiercon_mj.sim.config import SimConfig
from hiercon_mj.sim.knobs import RobotKnobs, resolve_preset
from hiercon_mj.wheels import quantize_speed as _quantize

__all__ = ["MujocoDriver"]

_OBJ = mujoco.mjtObj
_DEFAULT_SIM = SimConfig()


def _whole_steps(value: float, step: float, what: str) -> int:
    """``value / step`` as a whole number, or RateError naming ``what``."""
    if value == 0:
        return 0
    k = round(value / step)
    if abs(k * step - value) > 1e-9 * max(1.0, value / step) * step:
        raise RateError(f"{what} = {value!r} s is not a whole multiple of {step!r} s")
    return int(k)


class MujocoDriver(Driver):
    """N simulated Elisa-3 robots on a workspace's floor.

    Args:
        workspace: the cell partition drawn on the floor (any planning-layer workspace).
        robot_names: unique robot names (MJCF namescopes).
        sim: timestep, observation and command periods, default preset, robot model file.
        knobs: per-robot knobs; robots not in it get ``sim.preset``. Unknown names raise ``KeyError``.

    Raises:
        RateError: observation/command periods or latencies are not whole multiples of their base period.
        ConfigError: bad robot names, unknown preset, missing model file.

    The driver is reset (robots at the arena's default poses, seed 0) on construction; call
    :meth:`reset` to choose poses and seed.
    """

    def __init__(
        self,
        workspace: Workspace,
        robot_names: Sequence[str],
        *,
        sim: SimConfig = _DEFAULT_SIM,
        knobs: Mapping[str, RobotKnobs] | None = None,
    ) -> None:
        names = check_robot_names(robot_names)
        self.robot_names = names
        self.workspace = workspace
        self.sim = sim
        self._index = {n: i for i, n in enumerate(names)}
        knobs = dict(knobs or {})
        unknown = sorted(set(knobs) - set(names))
        if unknown:
            raise KeyError(f"knobs given for unknown robot {unknown[0]!r}; robots: {', '.join(names)}")
        default = resolve_preset(sim.preset)
        self.knobs: dict[str, RobotKnobs] = {n: knobs.get(n, default) for n in names}
        for n, k in self.knobs.items():
            if not isinstance(k, RobotKnobs):
                raise ConfigError(f"knobs for robot {n!r} must be RobotKnobs, got {k!r}")

        self.observation_period = float(sim.observation_period)
        self.command_period = float(sim.command_period)
        self._dt = float(sim.timestep)
        self._k_obs = check_rates(physics=self._dt, observation=self.observation_period)["observation"]
        self._k_cmd = check_rates(physics=self._dt, command=self.command_period)["command"]

        self._default_poses = default_poses(workspace, names)
        self._arena = build_arena(workspace, names, model_path=sim.model_path, poses=self._default_poses,
                                  timestep=self._dt)
        self._physics = mjcf.Physics.from_mjcf_model(self._arena)
        self._m: mujoco.MjModel = self._physics.model.ptr
        self._d: mujoco.MjData = self._physics.data.ptr
        self._lookup_indices()
        self._apply_knobs()
        self._renderers: dict[tuple[int, int], mujoco.Renderer] = {}
        self._closed = False
        self.reset(poses=self._default_poses, seed=0)

    # ------------------------------------------------------------------------------------ model lookup
    def _id(self, kind: mujoco.mjtObj, name: str) -> int:
        i = mujoco.mj_name2id(self._m, kind, name)
        if i < 0:
            raise ConfigError(f"robot model has no {kind.name[6:].lower()} {name!r} (is it an Elisa-3 model?)")
        return i

    def _lookup_indices(self) -> None:
        m = self._m
        N = len(self.robot_names)
        self._free_qpos = np.zeros(N, int)
        self._free_qvel = np.zeros(N, int)
        self._wheel_qpos = np.zeros((N, 2), int)
        self._wheel_qvel = np.zeros((N, 2), int)
        self._wheel_geom = np.zeros((N, 2), int)
        self._wheel_visual = np.zeros((N, 2), int)
        self._wheel_body = np.zeros((N, 2), int)
        self._act_p = np.zeros((N, 2), int)
        self._sens_pos = np.zeros(N, int)
        self._sens_quat = np.zeros(N, int)
        self._odo_base_model = np.zeros(N)
        for r, name in enumerate(self.robot_names):
            chassis = self._id(_OBJ.mjOBJ_BODY, f"{name}/chassis")
            frame = m.body_parentid[chassis]
            jnt = m.body_jntadr[frame]
            if jnt < 0 or m.jnt_type[jnt] != mujoco.mjtJoint.mjJNT_FREE:
                raise ConfigError(f"robot {name!r} has no free joint")
            self._free_qpos[r] = m.jnt_qposadr[jnt]
            self._free_qvel[r] = m.jnt_dofadr[jnt]
            for w, side in enumerate(("left", "right")):
                j = self._id(_OBJ.mjOBJ_JOINT, f"{name}/wheel_{side}")
                self._wheel_qpos[r, w] = m.jnt_qposadr[j]
                self._wheel_qvel[r, w] = m.jnt_dofadr[j]
                self._wheel_geom[r, w] = self._id(_OBJ.mjOBJ_GEOM, f"{name}/wheel_{side}_contact")
                self._wheel_visual[r, w] = mujoco.mj_name2id(m, _OBJ.mjOBJ_GEOM, f"{name}/wheel_{side}_visual")
                self._wheel_body[r, w] = self._id(_OBJ.mjOBJ_BODY, f"{name}/wheel_{side}")
                self._act_p[r, w] = self._id(_OBJ.mjOBJ_ACTUATOR, f"{name}/{side}_p")
            self._sens_pos[r] = m.sensor_adr[self._id(_OBJ.mjOBJ_SENSOR, f"{name}/pose_pos")]
            self._sens_quat[r] = m.sensor_adr[self._id(_OBJ.mjOBJ_SENSOR, f"{name}/pose_quat")]
            num = self._id(_OBJ.mjOBJ_NUMERIC, f"{name}/firmware_wheel_distance")
            self._odo_base_model[r] = m.numeric_data[m.numeric_adr[num]]
        # Nominal constants, read from the compiled model before any knob changes it.
        self._r_nom = m.geom_size[self._wheel_geom, 0].copy()  # (N, 2) [m]
        yl = m.body_pos[self._wheel_body[:, 0], 1]
        yr = m.body_pos[self._wheel_body[:, 1], 1]
        self._wheel_base = yl - yr  # (N,) [m]
        self._wmax_model = m.actuator_ctrlrange[self._act_p, 1].copy()  # (N, 2) [rad/s]
        self._flat_wheel_qpos = self._wheel_qpos.ravel()
        self._free_adr = {name: int(self._free_qpos[r]) for r, name in enumerate(self.robot_names)}
        self._flat_act_p = self._act_p.ravel()

    def set_knobs(self, name: str, knobs: RobotKnobs) -> None:
        """Replace robot ``name``'s sim-to-real knobs (sim only; takes effect at the next :meth:`reset`).

        Rebuilding the arena costs far more than a replay, so calibration swaps knobs on one driver.

        Raises:
            KeyError: unknown robot name.
            ConfigError: ``knobs`` is not a :class:`RobotKnobs`.
        """
        if name not in self._index:
            raise KeyError(f"unknown robot {name!r}; robots: {', '.join(self.robot_names)}")
        if not isinstance(knobs, RobotKnobs):
            raise ConfigError(f"knobs for robot {name!r} must be RobotKnobs, got {knobs!r}")
        self.knobs[name] = knobs
        self._apply_knobs()

    def _apply_knobs(self) -> None:
        m = self._m
        ks = [self.knobs[n] for n in self.robot_names]
        self._gain = np.array([k.wheel_gain for k in ks], float)
        scale = np.array([k.radius_scale for k in ks], float)
        r_true = self._r_nom * scale
        m.geom_size[self._wheel_geom, 0] = r_true
        # The collision bounds must grow with the sphere, or the broad phase skips its floor contact.
        m.geom_rbound[self._wheel_geom] = r_true
        m.geom_aabb[self._wheel_geom, 3:6] = r_true[..., None]
        m.body_pos[self._wheel_body, 2] = r_true  # axle height follows the radius: contact plane unchanged
        vis = self._wheel_visual >= 0
        m.geom_size[self._wheel_visual[vis], 0] = r_true[vis]
        self._wmax = np.array(
            [k.wheel_speed_max if k.wheel_speed_max is not None else self._wmax_model[i] for i, k in enumerate(ks)],
            float,
        )
        m.actuator_ctrlrange[self._act_p, 0] = -self._wmax
        m.actuator_ctrlrange[self._act_p, 1] = self._wmax
        self._deadband = np.array([k.deadband for k in ks], float).reshape(len(ks), 2)  # per wheel (left, right)
        self._lat = np.array(
            [_whole_steps(k.command_latency, self._dt, f"`command_latency` of robot {n!r}")
             for n, k in zip(self.robot_names, ks, strict=True)], int)
        self._lat_groups = [(int(L), np.flatnonzero(self._lat == L)) for L in np.unique(self._lat)]
        self._motor_noise = np.array([k.motor_noise for k in ks], float)
        self._pose_noise = np.array([k.pose_noise for k in ks], float)
        self._heading_noise = np.array([k.pose_heading_noise for k in ks], float)
        self._dropout = np.array([k.pose_dropout for k in ks], float)
        self._pose_lag = np.array(
            [_whole_steps(k.pose_latency, self.observation_period, f"`pose_latency` of robot {n!r}")
             for n, k in zip(self.robot_names, ks, strict=True)], int)
        self._odo_base = np.array(
            [k.odometry_wheel_base if k.odometry_wheel_base is not None else self._odo_base_model[i]
             for i, k in enumerate(ks)], float)
        self._odo_noise = np.array([k.odometry_noise for k in ks], float)
        self._speed_noise = np.array([k.speed_noise for k in ks], float)
        self._any_motor_noise = bool(self._motor_noise.any())
        self._any_pose_noise = bool(self._pose_noise.any() or self._heading_noise.any())
        self._any_dropout = bool(self._dropout.any())
        self._any_odo_noise = bool(self._odo_noise.any())
        self._any_speed_noise = bool(self._speed_noise.any())
        self._any_sensor_noise = self._any_pose_noise or self._any_odo_noise or self._any_speed_noise
        # Per-robot constants as Python scalars, for the tick-rate code.
        self._N = len(self.robot_names)
        scale = (self._r_nom / self._gain).tolist()  # measured rim increment per true wheel radian [m/rad]
        self._consts = [
            (int(self._sens_pos[i]), int(self._sens_quat[i]), int(self._wheel_qpos[i, 0]), int(self._wheel_qpos[i, 1]),
             int(self._wheel_qvel[i, 0]), int(self._wheel_qvel[i, 1]), scale[i][0], scale[i][1],
             1.0 / float(self._odo_base[i]))
            for i in range(self._N)
        ]
        self._pose_sigma = [(float(a), float(b)) for a, b in zip(self._pose_noise, self._heading_noise, strict=True)]
        self._odo_sigma = [(float(a), float(b)) for a, b in zip(self._odo_noise, self._speed_noise, strict=True)]
        self._deadband_list = self._deadband.tolist()
        self._inv_r_nom = (1.0 / self._r_nom).tolist()
        # _write_ctrl's per-wheel constants, broadcast exactly as the (N, 2) array expression would.
        shape = (self._N, 2)
        gain2 = np.broadcast_to(self._gain, shape).tolist()
        wmax2 = np.broadcast_to(self._wmax, shape).tolist()
        act = self._act_p.tolist()
        self._ctrl_consts = [
            (act[i][0], act[i][1], gain2[i][0], gain2[i][1], -wmax2[i][0], wmax2[i][0], -wmax2[i][1], wmax2[i][1])
            for i in range(self._N)
        ]
        self._motor_noise_col = self._motor_noise[:, None]
        self._lag_list = [int(v) for v in self._pose_lag]
        # Latency groups as plain index tuples; a zero-latency group skips the queue when nothing is due.
        self._lat_groups_t = [(lat, tuple(int(i) for i in idx)) for lat, idx in self._lat_groups]

    # ----------------------------------------------------------------------------------- public extras
    @property
    def physics(self) -> mjcf.Physics:
        """The dm_control physics (named access: ``physics.named.data.qpos['elisa1/wheel_left']``)."""
        return self._physics

    @property
    def model(self) -> mujoco.MjModel:
        """The compiled MuJoCo model (knobs applied)."""
        return self._m

    @property
    def data(self) -> mujoco.MjData:
        """The MuJoCo data."""
        return self._d

    @property
    def arena(self) -> mjcf.RootElement:
        """The MJCF arena this driver compiled."""
        return self._arena

    @property
    def timestep(self) -> float:
        """Physics timestep [s]."""
        return self._dt

    @property
    def physics_period(self) -> float:
        """The MuJoCo timestep [s] (:attr:`timestep`): the layers' periods are checked against it."""
        return self._dt

    @property
    def wheel_base(self) -> float:
        """Distance between the wheel contact points [m], from the model (first robot)."""
        return float(self._wheel_base[0])

    @property
    def wheel_radius(self) -> float:
        """Nominal wheel radius [m], from the model (first robot)."""
        return float(self._r_nom[0, 0])

    def wheel_speed_max(self, name: str) -> tuple[float, float]:
        """Top rim speed (left, right) [m/s] of robot ``name`` (true radius × top wheel speed)."""
        i = self._robot(name)
        return tuple(float(v) for v in self._wmax[i] * self._r_nom[i] * np.array(self.knobs[name].radius_scale))

    def true_pose(self, name: str) -> np.ndarray:
        """``(3,)`` ground-truth (x, y, θ) of robot ``name`` now (no noise, no latency)."""
        a = self._free_adr.get(name) if isinstance(name, str) else None
        if a is None:
            a = int(self._free_qpos[self._robot(name)])
        x, y, _, w, qx, qy, qz = self._d.qpos[a: a + 7].tolist()
        return np.array([x, y, math.atan2(2.0 * (w * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))])

    def true_wheel_speeds(self, name: str) -> np.ndarray:
        """``(2,)`` true (left, right) rim speeds [m/s] of robot ``name`` (joint speed × true radius)."""
        i = self._robot(name)
        return self._d.qvel[self._wheel_qvel[i]] * self._m.geom_size[self._wheel_geom[i], 0]

    def set_pose(self, name: str, pose: tuple[float, float, float]) -> None:
        """Teleport robot ``name`` to (x [m], y [m], θ [rad]) at rest (forced-deviation tests).

        The pose source sees the new pose at once (a fresh sample is taken, with noise); the odometry
        does not (the robot cannot feel being picked up). Raises ``KeyError`` for an unknown name.
        """
        self._check_open()
        i = self._robot(name)
        x, y, th = _pose3(pose, name)
        a, v = self._free_qpos[i], self._free_qvel[i]
        self._d.qpos[a: a + 7] = (x, y, 0.0, math.cos(th / 2), 0.0, 0.0, math.sin(th / 2))
        self._d.qvel[v: v + 6] = 0.0
        mujoco.mj_forward(self._m, self._d)
        self._sensor_step = self._n
        self._sample_poses()

    def render(self, width: int = 640, height: int = 480, *, camera: str | int | None = None) -> np.ndarray:
        """An offscreen frame, ``(height, width, 3)`` uint8 RGB.

        ``camera``: ``"overview"`` (default, top-down over the workspace), ``"perspective"``, any camera
        name or id of the model, or -1 for the free camera. Needs an OpenGL context (``MUJOCO_GL=egl`` or
        ``osmesa`` headless); errors from the GL layer propagate.
        """
        self._check_open()
        if not (isinstance(width, int) and isinstance(height, int) and width > 0 and height > 0):
            raise ValueError(f"`width` and `height` must be positive integers, got {width!r} x {height!r}")
        cam = "overview" if camera is None else camera
        if isinstance(cam, str) and mujoco.mj_name2id(self._m, _OBJ.mjOBJ_CAMERA, cam) < 0:
            cams = [mujoco.mj_id2name(self._m, _OBJ.mjOBJ_CAMERA, k) for k in range(self._m.ncam)]
            raise ValueError(f"unknown camera {cam!r}; cameras: {', '.join(cams)}")
        key = (width, height)
        if key not in self._renderers:
            self._renderers[key] = mujoco.Renderer(self._m, height=height, width=width)
        r = self._renderers[key]
        r.update_scene(self._d, camera=cam)
        return r.render().copy()

    # ------------------------------------------------------------------------------------ Driver API
    def reset(
        self, *, poses: Mapping[str, tuple[float, float, float]] | None = None, seed: int | None = None
    ) -> Observation:
        """Robots at ``poses`` (robots left out: the arena's default poses) at rest; time 0; reseed.

        ``seed`` seeds three independent streams: motor noise, sensor noise (pose, odometry, measured
        speeds) and pose dropouts; ``None`` draws fresh entropy. The odometry restarts at the given
        poses. Raises ``KeyError`` for a pose of an unknown robot, ``ValueError`` for a malformed pose.
        """
        self._check_open()
        poses = dict(poses or {})
        for name in poses:
            self._robot(name)
        m, d = self._m, self._d
        mujoco.mj_resetData(m, d)
        N = len(self.robot_names)
        start = np.zeros((N, 3))
        for i, name in enumerate(self.robot_names):
            x, y, th = _pose3(poses.get(name, self._default_poses[name]), name)
            th = math.pi - ((math.pi - th) % (2.0 * math.pi))  # into (-π, π]
            start[i] = (x, y, th)
            a = self._free_qpos[i]
            d.qpos[a: a + 7] = (x, y, 0.0, math.cos(th / 2), 0.0, 0.0, math.sin(th / 2))
        mujoco.mj_forward(m, d)
        self._sensor_step = 0
        motor, sensor, dropout = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(3))
        self._rng_motor, self._rng_sensor, self._rng_dropout = motor, sensor, dropout
        self._n = 0
        # Per-robot (left, right) pairs as Python floats: the tick code is scalar (see _sample_poses).
        self._requested = [[0.0, 0.0] for _ in range(N)]  # firmware set-points after radio + deadband [rad/s]
        self._target = [(0.0, 0.0)] * N  # set-points in effect (after latency) [rad/s]
        self._noise = [(0.0, 0.0)] * N  # relative motor noise in effect
        self._pending: list[tuple[int, int, tuple[int, ...], tuple[tuple[float, float], ...]]] = []
        self._seq = 0
        self._last_cmd_tick = -1
        self._ctrl_dirty = True
        self._odom = start.tolist()  # firmware odometry (x, y, θ) per robot
        self._wheel_prev = [tuple(q) for q in d.qpos[self._wheel_qpos].tolist()]
        self._speeds = [(0.0, 0.0)] * N  # measured rim speeds (left, right) [m/s]
        K = int(self._pose_lag.max()) + 1
        # Ring buffer of pose samples: K rows of N (x, y, θ) tuples, validity flags and sample times [s].
        self._buf_pose: list[list[tuple[float, float, float]]] = [[tuple(p) for p in start.tolist()]] * K
        self._buf_valid: list[list[bool]] = [[True] * N] * K
        self._buf_time = [0.0] * K
        self._head = K - 1
        self._sample_poses()
        # Fill the history with the first sample, so a lagged pose source starts at the start pose.
        # (Rows are replaced, never mutated, so sharing one row object is safe.)
        self._buf_pose = [self._buf_pose[self._head]] * K
        self._buf_valid = [self._buf_valid[self._head]] * K
        return self.observe()

    def observe(self) -> Observation:
        """Latest pose samples (with their lag), odometry and measured wheel speeds; never advances time."""
        if self._closed:
            raise DriverError("the MuJoCo driver is closed")
        K = len(self._buf_time)
        head = self._head
        buf_pose, buf_valid, buf_time = self._buf_pose, self._buf_valid, self._buf_time
        odom, speeds, lag = self._odom, self._speeds, self._lag_list
        array, make = np.array, RobotObservation.make
        robots = {}
        for i, name in enumerate(self.robot_names):
            j = (head - lag[i]) % K
            valid = buf_valid[j][i]
            robots[name] = make(array(buf_pose[j][i]) if valid else None, buf_time[j], array(odom[i]),
                                array(speeds[i]), {"link": True, "pose": valid}, None)
        return Observation(self._n * self._dt, robots)

    def command(self, wheel_speeds: Mapping[str, WheelSpeeds]) -> None:
        """Set wheel set-points [m/s] (quantized to the radio byte; sent on the next command tick).

        Raises ``KeyError`` for an unknown robot, ``ValueError`` for a non-finite speed.
        """
        if self._closed:
            raise DriverError("the MuJoCo driver is closed")
        req = self._requested
        index = self._index
        for name, ws in wheel_speeds.items():
            i = index.get(name) if isinstance(name, str) else None
            if i is None:
                i = self._robot(name)
            left, right = float(ws.left), float(ws.right)
            if not (math.isfinite(left) and math.isfinite(right)):
                raise ValueError(f"wheel speeds of robot {name!r} must be finite, got {ws!r}")
            dbl, dbr = self._deadband_list[i]  # each wheel's firmware deadband [m/s]
            inv_r = self._inv_r_nom[i]
            ql, qr = _quantize(left), _quantize(right)
            req[i] = [0.0 if abs(ql) < dbl else ql * inv_r[0], 0.0 if abs(qr) < dbr else qr * inv_r[1]]

    def wait_until(self, t: float) -> None:
        """Step physics to the first physics step at or after ``t`` [s] (a no-op for ``t`` <= time).

        Between command/observation ticks the physics runs in one ``mj_step(nstep)`` call. Raises
        ``ValueError`` for a non-finite ``t``.
        """
        if self._closed:
            raise DriverError("the MuJoCo driver is closed")
        try:
            t = float(t)
        except (TypeError, ValueError):
            raise ValueError(f"`t` must be a time [s], got {t!r}") from None
        if not math.isfinite(t):
            raise ValueError(f"`t` must be a finite time [s], got {t!r}")
        target = math.ceil(t / self._dt - 1e-9)
        n = self._n
        if target <= n:
            return
        m, d = self._m, self._d
        k_obs, k_cmd = self._k_obs, self._k_cmd
        pending = self._pending
        tgt = self._target
        while n < target:
            if n % k_cmd == 0 and n != self._last_cmd_tick:
                self._radio_tick(n)
            while pending and pending[0][0] <= n:
                _, _, idx, val = heapq.heappop(pending)
                for i, v in zip(idx, val, strict=True):
                    tgt[i] = v
                self._ctrl_dirty = True
            if self._ctrl_dirty:
                self._write_ctrl()
            nxt = min(target, (n // k_obs + 1) * k_obs, (n // k_cmd + 1) * k_cmd)
            if pending and pending[0][0] < nxt:
                nxt = pending[0][0]
            mujoco.mj_step(m, d, nstep=nxt - n)
            n = self._n = nxt
            self._sensor_step = n - 1  # mj_step evaluates sensors before its last integration
            if n % k_obs == 0:
                self._sample_poses()

    @property
    def time(self) -> float:
        """Simulated time [s] = physics steps × timestep (exact, no accumulated rounding)."""
        return self._n * self._dt

    def close(self) -> None:
        """Stop the robots and free the renderers. Idempotent; later calls raise DriverError."""
        if self._closed:
            return
        self.stop()
        for r in self._renderers.values():
            r.close()
        self._renderers.clear()
        self._closed = True

    # --------------------------------------------------------------------------------------- internals
    def _robot(self, name: str) -> int:
        try:
            return self._index[name]
        except (KeyError, TypeError):
            raise KeyError(f"unknown robot {name!r}; robots: {', '.join(self.robot_names)}") from None

    def _check_open(self) -> None:
        if getattr(self, "_closed", False):
            raise DriverError("the MuJoCo driver is closed")

    def _radio_tick(self, n: int) -> None:
        """Send the latest set-points (one radio exchange) and redraw the motor noise."""
        self._last_cmd_tick = n
        pending = self._pending
        req = self._requested
        for lat, idx in self._lat_groups_t:
            self._seq += 1
            val = tuple((req[i][0], req[i][1]) for i in idx)
            if lat == 0 and not (pending and pending[0][0] <= n):
                # Due now with nothing queued before it: exactly what the push + pop in wait_until does.
                tgt = self._target
                for i, v in zip(idx, val, strict=True):
                    tgt[i] = v
            else:
                heapq.heappush(pending, (n + lat, self._seq, idx, val))
        if self._any_motor_noise:
            self._noise = [tuple(r) for r in
                           (self._rng_motor.standard_normal((self._N, 2)) * self._motor_noise_col).tolist()]
        self._ctrl_dirty = True

    def _write_ctrl(self) -> None:
        """ctrl = clip(gain · target · (1 + noise), ±wheel_speed_max) per wheel [rad/s] (scalar twin of the
        (N, 2) array expression: same operations in the same order, so the same doubles)."""
        ctrl = self._d.ctrl
        for (al, ar, gl, gr, lol, hil, lor, hir), (tl, tr), (nl, nr) in zip(
                self._ctrl_consts, self._target, self._noise, strict=True):
            wl = gl * tl * (1.0 + nl)
            wr = gr * tr * (1.0 + nr)
            ctrl[al] = hil if wl > hil else (lol if wl < lol else wl)
            ctrl[ar] = hir if wr > hir else (lor if wr < lor else wr)
        self._ctrl_dirty = False

    def _sample_poses(self) -> None:
        """One pose-source sample (noise, dropout) and one firmware odometry update, at the current time.

        Per-robot scalar arithmetic: for the team sizes of interest (1..10) it is several times faster than
        a dozen NumPy calls on arrays of a few elements, and this runs every observation period.
        """
        d = self._d
        N = self._N
        sd = d.sensordata.tolist()
        qpos = d.qpos.tolist()
        qvel = d.qvel.tolist()
        # One draw per tick for all sensor noise (pose, odometry, speeds): fewer calls, same stream.
        z = self._rng_sensor.standard_normal(7 * N).tolist() if self._any_sensor_noise else None
        K = len(self._buf_time)
        self._head = h = (self._head + 1) % K
        if self._any_dropout:
            self._buf_valid[h] = (self._rng_dropout.random(N) >= self._dropout).tolist()
        else:
            self._buf_valid[h] = [True] * N
        self._buf_time[h] = self._sensor_step * self._dt
        rows = []
        prev = self._wheel_prev
        two_pi = 2.0 * math.pi
        atan2, cos, sin = math.atan2, math.cos, math.sin
        for i, c in enumerate(self._consts):
            # c = (pos adr, quat adr, qpos l, qpos r, qvel l, qvel r, scale l, scale r, 1/base)
            p, qa = c[0], c[1]
            x, y = sd[p], sd[p + 1]
            w, qx, qy, qz = sd[qa], sd[qa + 1], sd[qa + 2], sd[qa + 3]
            yaw = atan2(2.0 * (w * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
            if z is not None:
                sp, sh = self._pose_sigma[i]
                x += z[7 * i] * sp
                y += z[7 * i + 1] * sp
                yaw = math.pi - ((math.pi - (yaw + z[7 * i + 2] * sh)) % two_pi)
            rows.append((x, y, yaw))
            # Firmware odometry: measured increments = true increments / gain (back-EMF), times r_nominal.
            ql, qr = qpos[c[2]], qpos[c[3]]
            dl = (ql - prev[i][0]) * c[6]
            dr = (qr - prev[i][1]) * c[7]
            prev[i] = (ql, qr)
            vl, vr = qvel[c[4]] * c[6], qvel[c[5]] * c[7]
            if z is not None:
                so, sv = self._odo_sigma[i]
                dl *= 1.0 + z[7 * i + 3] * so
                dr *= 1.0 + z[7 * i + 4] * so
                vl += z[7 * i + 5] * sv
                vr += z[7 * i + 6] * sv
            o = self._odom[i]
            dth = (dr - dl) * c[8]
            mid = o[2] + 0.5 * dth
            dc = 0.5 * (dl + dr)
            o[0] += dc * cos(mid)
            o[1] += dc * sin(mid)
            o[2] = math.pi - ((math.pi - (o[2] + dth)) % two_pi)
            self._speeds[i] = (vl, vr)
        self._buf_pose[h] = rows


def _yaw(quat: np.ndarray) -> np.ndarray:
    """Heading [rad] of ``(N, 4)`` unit quaternions (w, x, y, z) about +z."""
    w, x, y, z = quat[:, 0], quat[:, 1], quat[:, 2], quat[:, 3]
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _pose3(pose: Sequence[float], name: str) -> tuple[float, float, float]:
    try:
        x, y, th = (float(v) for v in pose)
    except (TypeError, ValueError):
        raise ValueError(f"pose of robot {name!r} must be (x, y, theta), got {pose!r}") from None
    if not all(math.isfinite(v) for v in (x, y, th)):
        raise ValueError(f"pose of robot {name!r} must be finite, got {pose!r}")
    return x, y, th
