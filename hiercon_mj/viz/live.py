"""Live meshcat view of a run (``hiercon run ... --view``): a passive, throttled observer of the loop.

The view never changes what the run does: it reads what the loop hands it, draws at most
``max_rate_hz`` times per second of *wall* time, and an update that falls inside the rate limit only
stores the newest data (a few µs). If the meshcat server stops answering, the view warns once and turns
itself off; the run goes on.

Wiring into the runtime loop (:class:`hiercon_mj.runtime.hierarchy.Hierarchy`), two equivalent ways:

1. **Tee the run log (no change to the loop).** Every signal the view needs is already written to the
   run log, so wrap the writer::

       view = LiveView(workspace, robot_names, model=driver_model_or_None)
       log = LogTee(writer, view)          # same .write / .write_robot / .flush / .close as RunLogWriter
       Hierarchy(exp, components, driver, log=log, ...).run()
       view.close()                        # (LogTee.close() closes the writer only)

   :class:`LogTee` forwards each message to the writer, then to :meth:`LiveView.on_message`, which maps
   ``/plan`` → :meth:`LiveView.on_plan`, ``/robot/<r>/mpc`` → :meth:`LiveView.on_mpc`,
   ``/robot/<r>/reference`` → the robot's reference, ``/robot/<r>/pose_true`` (else ``estimate``) →
   :meth:`LiveView.update`. Poses arrive as often as the log decimates them (``run.log_pose_every``).

2. **Explicit calls**, if the loop should not depend on the log:

   * after the initial plan and after every successful replan (``Hierarchy._log_plan`` with a plan):
     ``view.on_plan(plan)`` (a :class:`~hiercon_mj.planning.Plan`, or ``{robot: [cells...]}``);
   * after each successful MPC solve (``Hierarchy._solve_all``): ``view.on_mpc(robot, res.states)``;
   * once per estimator tick at the end of ``Hierarchy._sense`` (or per tracker tick in ``_bottom``):
     ``view.update(t, {name: (x, y, θ)}, {name: ref})`` with the true (or estimated) poses and the
     references (:class:`~hiercon_mj.tracking.Reference` or ``(px, py)``); skipped calls are cheap;
   * ``view.close()`` at the end of the run (in a ``finally``).

The meshcat server runs in a child process bound to 127.0.0.1 (:mod:`hiercon_mj.viz.server`); its URL is
:attr:`LiveView.url` (printed by the CLI). Starting it costs about 0.5–1 s of wall time, once.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from collections.abc import Mapping, Sequence
from typing import Any

import meshcat
import mujoco
import numpy as np

from hiercon_mj.planning.workspace import Workspace
from hiercon_mj.viz.scene import ROOT, SceneBuilder, pose_matrix
from hiercon_mj.viz.server import MeshcatServer, ViewerError

#: Default wall-clock draw rate limit [Hz].
DEFAULT_MAX_RATE_HZ = 25.0


@dataclasses.dataclass
class LiveViewStats:
    """What the view did: calls, draws, skips, and the wall time spent [s] (draws and skipped calls)."""

    updates: int = 0
    draws: int = 0
    skipped: int = 0
    draw_s: float = 0.0
    server_start_s: float = 0.0
    scene_s: float = 0.0
    messages: int = 0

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

    Args:
        workspace: the run's workspace (cells coloured by label).
        robot_names: robots, in the run's order.
        model: the compiled MuJoCo arena the robots' geometry is read from (e.g. the MuJoCo driver's
            ``physics.model.ptr``); ``None`` compiles :func:`hiercon_mj.sim.build_arena` for the workspace
            (the same model, for drivers without one).
        max_rate_hz: most draws per second of wall time (> 0).
        server: an existing :class:`MeshcatServer` to draw into (not closed by :meth:`close`); default a
            new one, owned and closed by the view.
        open_browser: open the page in the default browser.
        out: stream for the one-line URL notice and warnings (default ``sys.stderr``; ``None``: silent).

    Raises:
        ValueError: ``max_rate_hz`` not positive.
        ViewerError: the meshcat server could not be started.
    """

    def __init__(self, workspace: Workspace, robot_names: Sequence[str], *, model: mujoco.MjModel | None = None,
                 max_rate_hz: float = DEFAULT_MAX_RATE_HZ, server: MeshcatServer | None = None,
                 open_browser: bool = False, out: Any = sys.stderr) -> None:
        if not (isinstance(max_rate_hz, int | float) and max_rate_hz > 0 and math.isfinite(max_rate_hz)):
            raise ValueError(f"`max_rate_hz` must be a positive number, got {max_rate_hz!r}")
        self.stats = LiveViewStats()
        self._out = out
        self._min_interval = 1.0 / float(max_rate_hz)
        self._own_server = server is None
        self.server = server if server is not None else MeshcatServer()
        self.stats.server_start_s = self.server.start_s if self._own_server else 0.0
        t0 = time.perf_counter()
        self._window = self.server.window()
        self.vis = meshcat.Visualizer(window=self._window)
        self.robots = tuple(robot_names)
        self.scene = SceneBuilder(self.vis, workspace, self.robots, model=model)
        self.enabled = True
        self._next_draw = 0.0
        self._poses: dict[str, tuple[float, float, float]] = {}
        self._refs: dict[str, tuple[float, float]] = {}
        self._pending_plan: dict[str, list[str]] | None = None
        self._pending_mpc: dict[str, np.ndarray] = {}
        self._shown_refs: set[str] = set()
        self._truth: set[str] = set()  # robots whose ground-truth poses are in the message stream
        self._closed = False
        self._guard(self._draw_static)
        self.stats.scene_s = time.perf_counter() - t0
        if out is not None:
            print(f"live view: {self.url}", file=out)
        if open_browser:
            self._window.open()

    @property
    def url(self) -> str:
        """The viewer page (``http://127.0.0.1:PORT/static/``)."""
        return self.server.web_url

    # -- inputs (cheap: store, draw later) ----------------------------------------------------------------
    def on_plan(self, plan: Any) -> None:
        """A new plan (initial or replan): its cell paths are drawn at the next draw. See :func:`plan_paths`."""
        self._pending_plan = plan_paths(plan)

    def on_mpc(self, robot: str, states: np.ndarray) -> None:
        """A new MPC prediction of ``robot``: ``states`` ``(N + 1, 4)`` (px, py, vx, vy) or ``(N + 1, 2)`` [m]."""
        s = np.asarray(states, dtype=float)
        if s.ndim != 2 or s.shape[0] == 0 or s.shape[1] < 2:
            return  # a failed solve logs no states; nothing to draw
        self._pending_mpc[robot] = s[:, :2].copy()

    def update(self, t: float, poses: Mapping[str, Sequence[float]],
               references: Mapping[str, Any] | None = None) -> bool:
        """Robot poses (x [m], y [m], θ [rad]) and references at driver time ``t`` [s]; draws if the rate allows.

        Returns:
            whether this call drew (``False``: inside the rate limit, or the view is off).
        """
        self.stats.updates += 1
        for name, p in poses.items():
            self._poses[name] = (float(p[0]), float(p[1]), float(p[2]))
        if references:
            for name, ref in references.items():
                xy = _ref_xy(ref)
                if xy is not None:
                    self._refs[name] = xy
        now = time.perf_counter()
        if not self.enabled or now < self._next_draw:
            self.stats.skipped += 1
            return False
        self._next_draw = now + self._min_interval
        self._guard(self._draw_dynamic)
        self.stats.draws += 1
        self.stats.draw_s += time.perf_counter() - now
        return True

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
            xy = (message.get("px"), message.get("py"))
            if xy[0] is not None and xy[1] is not None:
                self._refs[robot] = (float(xy[0]), float(xy[1]))
        elif kind == "pose_true" or (kind == "estimate" and robot not in self._truth):
            if kind == "pose_true":
                self._truth.add(robot)
            x, y, th = message.get("x"), message.get("y"), message.get("theta")
            if x is not None and y is not None and th is not None:
                self.update(float(t), {robot: (x, y, th)})

    def close(self) -> None:
        """Stop drawing and, if the view started its server, stop it (the page goes blank). Idempotent."""
        if self._closed:
            return
        self._closed = True
        self.enabled = False
        self._window.close()
        if self._own_server:
            self.server.close()

    def __enter__(self) -> LiveView:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- drawing --------------------------------------------------------------------------------------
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

    def _draw_dynamic(self) -> None:
        root = self.vis[ROOT]
        if self._pending_plan is not None:
            paths, self._pending_plan = self._pending_plan, None
            for robot, cells in paths.items():
                if robot in self.robots:
                    self.scene.draw_plan(robot, [c for c in cells if c in self.scene.workspace])
        if self._pending_mpc:
            pending, self._pending_mpc = self._pending_mpc, {}
            for robot, pts in pending.items():
                self.scene.draw_horizon(robot, pts)
        for robot, (x, y, th) in self._poses.items():
            root[f"robots/{robot}"].set_transform(pose_matrix(x, y, th))
        for robot, (x, y) in self._refs.items():
            if robot not in self._shown_refs:
                root[f"reference/{robot}"].set_property("visible", True)
                self._shown_refs.add(robot)
            root[f"reference/{robot}"].set_transform(pose_matrix(x, y, 0.0, 0.004))
        self.stats.messages = self._window.messages_sent


class LogTee:
    """A run-log writer that also feeds a :class:`LiveView` (``Hierarchy(..., log=LogTee(writer, view))``).

    Has the writer interface the loop uses (``write``, ``write_robot``, ``flush``, ``close``, ``closed``,
    ``message_count``); :meth:`close` closes the writer, not the view.
    """

    def __init__(self, writer: Any, view: LiveView) -> None:
        self.writer = writer
        self.view = view

    def write(self, topic: str, t: float, message: Mapping[str, Any]) -> None:
        self.writer.write(topic, t, message)
        self.view.on_message(topic, t, message)

    def write_robot(self, robot: str, kind: str, t: float, message: Mapping[str, Any]) -> None:
        self.writer.write_robot(robot, kind, t, message)
        self.view.on_message(f"/robot/{robot}/{kind}", t, message)

    def flush(self) -> None:
        self.writer.flush()

    def close(self) -> None:
        self.writer.close()

    @property
    def closed(self) -> bool:
        return bool(self.writer.closed)

    @property
    def message_count(self) -> int:
        return int(self.writer.message_count)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.writer, name)

    def __enter__(self) -> LogTee:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
