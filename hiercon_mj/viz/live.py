"""Live meshcat view of a run (``hiercon run ... --view``): a passive, throttled observer of the loop.

The view never changes what the run does: it reads what the loop hands it; every input call only stores
the newest data under a lock (a few µs), and a background thread draws at most ``max_rate_hz`` times per
second of *wall* time (the zmq round trips to the server never block the loop). If the meshcat server
stops answering, the view warns once and turns itself off; the run goes on.

Wiring into the runtime loop (:class:`hiercon_mj.runtime.hierarchy.Hierarchy`), two equivalent ways:

1. **Tee the run log (no change to the loop).** Every signal the view needs is already written to the
   run log, so wrap the writer. In :func:`hiercon_mj.runtime.runner.run_experiment`, right after the
   ``log = RunLogWriter(...)`` line (``log`` may be ``None`` for ``out_dir=None``)::

       live = None
       if view:                                   # new keyword of run_experiment; `hiercon run --view`
           from hiercon_mj.viz.live import LiveView, LogTee
           live = LiveView(comps.workspace, [r.name for r in exp.robots],
                           model=getattr(driver, "model", None))   # MujocoDriver.model: its MjModel
           log = LogTee(log, live)                # writer or None; same interface as RunLogWriter
       hierarchy = Hierarchy(exp, comps, driver, log=log, ...)
       ...
       finally:
           if log is not None:
               log.close()                        # closes the writer, not the view
           if live is not None:
               live.close()                       # stops the server: the page goes blank

   (To keep the page up after the run, call ``live.hold()`` — draws the last state and waits for Ctrl-C —
   before ``close()``; a browser that connects later still gets the whole scene.)
   :class:`LogTee` forwards each message to the writer, then to :meth:`LiveView.on_message`, which maps
   ``/plan`` → :meth:`LiveView.on_plan`, ``/robot/<r>/mpc`` → :meth:`LiveView.on_mpc`,
   ``/robot/<r>/reference`` → the robot's reference, ``/robot/<r>/pose_true`` (else ``estimate``) →
   :meth:`LiveView.update`. Poses arrive at the log's pose period (``run.pose_log_period``, default the
   tracker period), far above the draw rate.

2. **Explicit calls**, if the loop should not depend on the log:

   * after the initial plan and after every successful replan (``Hierarchy._log_plan`` with a plan):
     ``view.on_plan(plan)`` (a :class:`~hiercon_mj.planning.Plan`, or ``{robot: [cells...]}``);
   * after each successful MPC solve (``Hierarchy._solve_all``): ``view.on_mpc(robot, res.states)``;
   * once per estimator tick at the end of ``Hierarchy._sense`` (or per tracker tick in ``_bottom``):
     ``view.update(t, {name: (x, y, θ)}, {name: ref})`` with the true (or estimated) poses and the
     references (:class:`~hiercon_mj.tracking.Reference` or ``(px, py)``);
   * ``view.close()`` at the end of the run (in a ``finally``).

The meshcat server runs in a child process bound to 127.0.0.1 (:mod:`hiercon_mj.viz.server`); its URL is
:attr:`LiveView.url` (printed by the CLI). Starting it costs about 0.5–1 s of wall time, once.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from typing import Any

import meshcat
import mujoco
import numpy as np

from hiercon_mj.planning.workspace import Workspace
from hiercon_mj.viz.scene import ROOT, SceneBuilder, pose_matrix
from hiercon_mj.viz.server import MeshcatServer, ViewerError

#: Default wall-clock draw rate limit [Hz]. A draw costs 0.3 ms of CPU on an idle machine but up to ~3 ms
#: when the cores are shared (measured by ``hiercon bench liveview``); 10 Hz keeps that within ~3 % of the
#: wall time while a simulation runs many times faster than real time.
DEFAULT_MAX_RATE_HZ = 10.0


@dataclasses.dataclass
class LiveViewStats:
    """What the view did.

    Attributes:
        updates: :meth:`LiveView.update` calls (including those from :meth:`LiveView.on_message`).
        draws: scene updates sent to the server.
        draw_s: wall time [s] spent drawing (in the drawing thread when threaded).
        draw_cpu_s: CPU time [s] the drawing thread spent drawing (``time.thread_time``).
        server_start_s: wall time [s] to start the meshcat server (0 for a shared one).
        scene_s: wall time [s] to draw the static scene (compile the arena if needed, cells, robots).
        messages: meshcat commands sent so far.
        requests: zmq requests sent so far (one per draw: the commands of a draw go as one batch).
    """

    updates: int = 0
    draws: int = 0
    draw_s: float = 0.0
    draw_cpu_s: float = 0.0
    server_start_s: float = 0.0
    scene_s: float = 0.0
    messages: int = 0
    requests: int = 0

    def to_json(self) -> dict[str, float]:
        return dataclasses.asdict(self)


def plan_paths(plan: Any) -> dict[str, list[str]]:
    """Cell path per robot of a plan: prefix, then the suffix closed into a loop (``suffix + [suffix[0]]``).

    Accepts a :class:`~hiercon_mj.planning.Plan` (``.robots[name].prefix/.suffix``), a ``/plan`` log message
    (``{"robots": {name: {"prefix": [...], "suffix": [...]}}}``) or a mapping ``{robot: [cells...]}``.

    Raises:
        TypeError: none of these forms.
    """
    robots = getattr(plan, "robots", None)
    if robots is None and isinstance(plan, Mapping):
        robots = plan.get("robots", None) if "robots" in plan else None
        if robots is None:
            return {str(k): [str(c) for c in v] for k, v in plan.items()}
    if not isinstance(robots, Mapping):
        raise TypeError(f"`plan` must be a Plan, a /plan message or {{robot: [cells]}}, got {type(plan).__name__}")
    out = {}
    for name, rp in robots.items():
        prefix = list(rp["prefix"] if isinstance(rp, Mapping) else rp.prefix)
        suffix = list(rp["suffix"] if isinstance(rp, Mapping) else rp.suffix)
        path = prefix + suffix
        if suffix:
            path.append(suffix[0])
        out[str(name)] = [str(c) for c in path]
    return out


def _ref_xy(ref: Any) -> tuple[float, float] | None:
    if ref is None:
        return None
    p = getattr(ref, "p", ref)
    x, y = float(p[0]), float(p[1])
    return (x, y) if math.isfinite(x) and math.isfinite(y) else None


class LiveView:
    """A meshcat view that the runtime loop feeds (see the module docstring for where to call what).

    Inputs (:meth:`on_plan`, :meth:`on_mpc`, :meth:`update`, :meth:`on_message`) only store the newest
    data under a lock (a few µs). Drawing happens in a background thread (``threaded=True``, default) at
    most ``max_rate_hz`` times per wall second, so the zmq round trips to the server (~0.2 ms each, more
    on a loaded machine) never block the loop; with ``threaded=False`` the calling thread draws inside
    :meth:`update` when the rate limit allows.

    Args:
        workspace: the run's workspace (cells coloured by label).
        robot_names: robots, in the run's order.
        model: the compiled MuJoCo arena the robots' geometry is read from (e.g. the MuJoCo driver's
            ``physics.model.ptr``); ``None`` compiles :func:`hiercon_mj.sim.build_arena` for the workspace
            (the same model, for drivers without one).
        max_rate_hz: most draws per second of wall time (> 0).
        threaded: draw in a background thread (default) or in the caller's :meth:`update`.
        server: an existing :class:`MeshcatServer` to draw into (not closed by :meth:`close`); default a
            new one, owned and closed by the view.
        open_browser: open the page in the default browser.
        out: stream for the one-line URL notice and warnings (default ``"stderr"``: ``sys.stderr`` as it is
            when the view is made; ``None``: silent).

    Raises:
        ValueError: ``max_rate_hz`` not positive.
        ViewerError: the meshcat server could not be started.
    """

    def __init__(self, workspace: Workspace, robot_names: Sequence[str], *, model: mujoco.MjModel | None = None,
                 max_rate_hz: float = DEFAULT_MAX_RATE_HZ, threaded: bool = True,
                 server: MeshcatServer | None = None, open_browser: bool = False, out: Any = "stderr") -> None:
        if not (isinstance(max_rate_hz, int | float) and max_rate_hz > 0 and math.isfinite(max_rate_hz)):
            raise ValueError(f"`max_rate_hz` must be a positive number, got {max_rate_hz!r}")
        self.stats = LiveViewStats()
        self._out = sys.stderr if out == "stderr" else out  # resolved now: the caller's current stderr
        self._min_interval = 1.0 / float(max_rate_hz)
        self._own_server = server is None
        self.server = server if server is not None else MeshcatServer()
        try:
            self._setup(workspace, robot_names, model, threaded, open_browser)
        except BaseException:
            if self._own_server:
                self.server.close()
            raise

    def _setup(self, workspace: Workspace, robot_names: Sequence[str], model: mujoco.MjModel | None,
               threaded: bool, open_browser: bool) -> None:
        self.stats.server_start_s = self.server.start_s if self._own_server else 0.0
        t0 = time.perf_counter()
        self._window = self.server.window()
        self.vis = meshcat.Visualizer(window=self._window)
        self.robots = tuple(robot_names)
        self.scene = SceneBuilder(self.vis, workspace, self.robots, model=model)
        self.enabled = True
        self._lock = threading.Lock()
        self._drawn = threading.Condition()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._version = 0  # inputs received
        self._drawn_version = 0  # inputs drawn
        self._next_draw = 0.0
        self._poses: dict[str, tuple[float, float, float]] = {}
        self._refs: dict[str, tuple[float, float]] = {}
        self._pending_plan: dict[str, list[str]] | None = None
        self._pending_mpc: dict[str, np.ndarray] = {}
        self._shown_refs: set[str] = set()
        self._truth: set[str] = set()  # robots whose ground-truth poses are in the message stream
        self._closed = False
        self._guard(lambda: self._batched(self._draw_static))
        self.stats.scene_s = time.perf_counter() - t0
        self._thread: threading.Thread | None = None
        if threaded:
            self._thread = threading.Thread(target=self._worker, name="hiercon-liveview", daemon=True)
            self._thread.start()
        if self._out is not None:
            print(f"live view: {self.url}", file=self._out)
        if open_browser:
            self._window.open()

    @property
    def url(self) -> str:
        """The viewer page (``http://127.0.0.1:PORT/static/``)."""
        return self.server.web_url

    # -- inputs (cheap: store, draw later) ----------------------------------------------------------------
    def on_plan(self, plan: Any) -> None:
        """A new plan (initial or replan): its cell paths are drawn at the next draw. See :func:`plan_paths`."""
        paths = plan_paths(plan)
        with self._lock:
            self._pending_plan = paths
            self._version += 1
        self._kick()

    def on_mpc(self, robot: str, states: np.ndarray) -> None:
        """A new MPC prediction of ``robot``: ``states`` ``(N + 1, 4)`` (px, py, vx, vy) or ``(N + 1, 2)`` [m]."""
        s = np.asarray(states, dtype=float)
        if s.ndim != 2 or s.shape[0] == 0 or s.shape[1] < 2:
            return  # a failed solve logs no states; nothing to draw
        with self._lock:
            self._pending_mpc[robot] = s[:, :2].copy()
            self._version += 1
        self._kick()

    def update(self, t: float, poses: Mapping[str, Sequence[float]],
               references: Mapping[str, Any] | None = None) -> None:
        """Robot poses (x [m], y [m], θ [rad]) and references at driver time ``t`` [s].

        ``references``: robot → :class:`~hiercon_mj.tracking.Reference` (its ``p`` is drawn) or ``(px, py)``.
        Drawn at the next draw allowed by the rate limit; calls in between only overwrite the stored data.
        """
        self.stats.updates += 1
        new_poses = {name: (float(p[0]), float(p[1]), float(p[2])) for name, p in poses.items()}
        new_refs = {}
        if references:
            for name, ref in references.items():
                xy = _ref_xy(ref)
                if xy is not None:
                    new_refs[name] = xy
        with self._lock:
            self._poses.update(new_poses)
            self._refs.update(new_refs)
            self._version += 1
        self._kick()

    def on_message(self, topic: str, t: float, message: Mapping[str, Any]) -> None:
        """One run-log message (topic names as in :mod:`hiercon_mj.runtime.log`), mapped onto the calls above."""
        if topic == "/plan":
            if message.get("success") and message.get("robots"):
                self.on_plan(message)
            return
        if not topic.startswith("/robot/"):
            return
        parts = topic.split("/")
        if len(parts) != 4:
            return
        robot, kind = parts[2], parts[3]
        if kind == "mpc":
            states = message.get("states")
            if message.get("success") and states is not None and len(states):
                self.on_mpc(robot, np.asarray(states, dtype=float))
        elif kind == "reference":
            x, y = message.get("px"), message.get("py")
            if x is not None and y is not None:
                with self._lock:
                    self._refs[robot] = (float(x), float(y))
                    self._version += 1  # drawn with the next pose (no wake-up of its own)
        elif kind == "pose_true" or (kind == "estimate" and robot not in self._truth):
            if kind == "pose_true":
                self._truth.add(robot)
            x, y, th = message.get("x"), message.get("y"), message.get("theta")
            if x is not None and y is not None and th is not None:
                self.update(float(t), {robot: (x, y, th)})

    def flush(self, timeout: float = 5.0) -> bool:
        """Draw everything received so far now (synchronous mode) or wait until the thread has (threaded).

        Returns:
            whether the newest input has been drawn (``False`` after ``timeout`` [s] or if the view is off).
        """
        if self._thread is None:
            self._draw_pending()
            return self.enabled
        with self._lock:
            target = self._version
        self._next_draw = 0.0
        self._wake.set()
        deadline = time.monotonic() + timeout
        with self._drawn:
            while self._drawn_version < target and self.enabled:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return False
                self._drawn.wait(min(remaining, 0.05))
                self._wake.set()
        return self.enabled and self._drawn_version >= target

    def hold(self, *, timeout: float | None = None) -> None:
        """After a run: draw the last state, then keep the server up until Ctrl-C (or ``timeout`` [s]).

        A browser that connects later still gets the whole scene (the server keeps it), so a fast
        simulated run can be looked at after it ended. Ctrl-C ends the wait quietly.
        """
        self.flush()
        if self._out is not None:
            print(f"live view: the run has ended; the scene stays at {self.url} until Ctrl-C", file=self._out)
        deadline = None if timeout is None else time.monotonic() + timeout
        try:
            while (deadline is None or time.monotonic() < deadline) and self.server.running():
                time.sleep(0.1 if deadline is None else max(0.0, min(0.1, deadline - time.monotonic())))
        except KeyboardInterrupt:
            pass

    def close(self) -> None:
        """Stop drawing and, if the view started its server, stop it (the page goes blank). Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=10.0)
        self.enabled = False
        self._window.close()
        if self._own_server:
            self.server.close()

    def __enter__(self) -> LiveView:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- drawing --------------------------------------------------------------------------------------
    def _kick(self) -> None:
        if self._thread is not None:
            if not self._wake.is_set():
                self._wake.set()
        elif self.enabled and time.perf_counter() >= self._next_draw:
            self._draw_pending()

    def _worker(self) -> None:
        while not self._stop.is_set():
            self._wake.wait(timeout=0.5)
            if self._stop.is_set():
                break
            self._wake.clear()
            wait = self._next_draw - time.perf_counter()
            if wait > 0 and self._stop.wait(wait):
                break
            self._draw_pending()

    def _draw_pending(self) -> None:
        if not self.enabled:
            return
        t0, c0 = time.perf_counter(), time.thread_time()
        self._next_draw = t0 + self._min_interval
        with self._lock:
            version = self._version
            plan, self._pending_plan = self._pending_plan, None
            mpc, self._pending_mpc = self._pending_mpc, {}
            poses = dict(self._poses)
            refs = dict(self._refs)
        self._guard(lambda: self._batched(self._draw_dynamic, plan, mpc, poses, refs))
        self.stats.draws += 1
        self.stats.draw_s += time.perf_counter() - t0
        self.stats.draw_cpu_s += time.thread_time() - c0
        self.stats.messages = self._window.messages_sent
        self.stats.requests = self._window.requests
        with self._drawn:
            self._drawn_version = version
            self._drawn.notify_all()

    def _batched(self, fn: Any, *args: Any) -> None:
        with self._window.batch():
            fn(*args)

    def _guard(self, fn: Any) -> None:
        if not self.enabled:
            return
        try:
            fn()
        except ViewerError as exc:
            self.enabled = False
            if self._out is not None:
                print(f"live view: turned off ({exc}); the run goes on", file=self._out)

    def _draw_static(self) -> None:
        self.scene.draw_static()
        for r in self.robots:
            self.scene.draw_markers(r)

    def _draw_dynamic(self, plan: dict[str, list[str]] | None, mpc: dict[str, np.ndarray],
                      poses: dict[str, tuple[float, float, float]], refs: dict[str, tuple[float, float]]) -> None:
        root = self.vis[ROOT]
        if plan is not None:
            for robot, cells in plan.items():
                if robot in self.robots:
                    self.scene.draw_plan(robot, [c for c in cells if c in self.scene.workspace])
        for robot, pts in mpc.items():
            if robot in self.robots:
                self.scene.draw_horizon(robot, pts)
        for robot, (x, y, th) in poses.items():
            if robot in self.robots:
                root[f"robots/{robot}"].set_transform(pose_matrix(x, y, th))
        for robot, (x, y) in refs.items():
            if robot not in self.robots:
                continue
            if robot not in self._shown_refs:
                root[f"reference/{robot}"].set_property("visible", True)
                self._shown_refs.add(robot)
            root[f"reference/{robot}"].set_transform(pose_matrix(x, y, 0.0, 0.004))


class LogTee:
    """A run-log writer that also feeds a :class:`LiveView` (``Hierarchy(..., log=LogTee(writer, view))``).

    Has the writer interface the loop uses (``write``, ``write_robot``, ``write_robots``, ``flush``,
    ``close``, ``closed``, ``message_count``). ``writer`` may be ``None`` (a run without a run directory):
    then only the view gets the messages. :meth:`close` closes the writer, not the view.
    """

    def __init__(self, writer: Any | None, view: LiveView) -> None:
        self.writer = writer
        self.view = view
        self._count = 0
        self._closed = False

    def write(self, topic: str, t: float, message: Mapping[str, Any]) -> None:
        if self.writer is not None:
            self.writer.write(topic, t, message)
        elif self._closed:
            raise ValueError("the log tee is closed")
        self._count += 1
        self.view.on_message(topic, t, message)

    def write_robot(self, robot: str, kind: str, t: float, message: Mapping[str, Any]) -> None:
        if self.writer is not None:
            self.writer.write_robot(robot, kind, t, message)
        elif self._closed:
            raise ValueError("the log tee is closed")
        self._count += 1
        self.view.on_message(f"/robot/{robot}/{kind}", t, message)

    def write_robots(self, t: float, messages: Sequence[tuple[str, str, Mapping[str, Any]]]) -> None:
        """:meth:`write_robot` for each ``(robot, kind, message)`` at ``t``: the writer's batch call where
        it has one."""
        batch = getattr(self.writer, "write_robots", None)
        if batch is None:
            for robot, kind, message in messages:
                self.write_robot(robot, kind, t, message)
            return
        batch(t, messages)
        self._count += len(messages)
        for robot, kind, message in messages:
            self.view.on_message(f"/robot/{robot}/{kind}", t, message)

    def flush(self) -> None:
        if self.writer is not None:
            self.writer.flush()

    def close(self) -> None:
        self._closed = True
        if self.writer is not None:
            self.writer.close()

    @property
    def closed(self) -> bool:
        return bool(self.writer.closed) if self.writer is not None else self._closed

    @property
    def message_count(self) -> int:
        return int(self.writer.message_count) if self.writer is not None else self._count

    def __enter__(self) -> LogTee:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
