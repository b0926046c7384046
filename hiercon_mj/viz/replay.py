"""Replay a recorded run in meshcat, from the log alone: a :class:`meshcat.animation.Animation` with a time slider.

The scene is :mod:`hiercon_mj.viz.scene`'s (workspace and robots rebuilt from ``/run/info`` and the
packaged ``models/elisa3.xml``), plus each robot's realised path as a static trail. Animated, on the
timeline's frame clock (:mod:`hiercon_mj.viz.timeline`):

* each robot's pose (position + quaternion keys at every frame);
* each robot's tracking reference (a sphere, position keys at every frame);
* each robot's MPC prediction as N + 1 beads, moved in a step at every solve (two keys per solve);
* the planned cell paths: one drawing per successful ``/plan`` event, shown (scale 1) from its event
  until the next one and hidden (scale ~0) otherwise.

meshcat's animation times are frame numbers of a clip with ``fps`` = the timeline's; frame = (t − t₀)·fps.
The static HTML export (:func:`export_html`) embeds the same scene and animation in one file, with the
cell names on the floor (the scene's) and a colour legend of the labels and robots over the page
(:func:`hiercon_mj.viz.scene.legend_html`).
"""

from __future__ import annotations

import math
from pathlib import Path

import meshcat
import meshcat.geometry as mg
import mujoco
import numpy as np
from meshcat.animation import Animation, AnimationClip, AnimationTrack

from hiercon_mj.runtime.log import RunLog
from hiercon_mj.viz.scene import ROOT, SceneBuilder, legend_html, polyline, pose_matrix
from hiercon_mj.viz.server import MeshcatServer
from hiercon_mj.viz.timeline import Timeline, load_timeline

#: Scale of a hidden plan drawing (three.js tolerates 0, but a tiny non-zero scale keeps matrices invertible).
HIDDEN_SCALE = 1e-6
#: Most points of a static trail (longer paths are subsampled evenly).
MAX_TRAIL_POINTS = 4000
_EPS_FRAMES = 1e-3


def _track(name: str, jstype: str, frames: list[float], values: list[list[float]]) -> AnimationTrack:
    return AnimationTrack(name, jstype, frames=list(frames), values=values)


def build_animation(scene: SceneBuilder, timeline: Timeline) -> Animation:
    """The replay's :class:`Animation` for a scene already drawn by :func:`draw_replay` (see the module docstring)."""
    fps = timeline.fps
    t0 = float(timeline.times[0])
    frames = [float(k) for k in range(len(timeline.times))]
    anim = Animation(default_framerate=fps)
    root = scene.vis[ROOT]

    def clip(path: str, tracks: list[AnimationTrack]) -> None:
        anim.clips[root[path].path] = AnimationClip(tracks={t.name: t for t in tracks}, fps=fps)

    for r in timeline.robots:
        tr = timeline.tracks[r]
        pos = [[float(x), float(y), 0.0] for x, y, _ in tr.poses]
        quat = [[0.0, 0.0, math.sin(th / 2), math.cos(th / 2)] for _, _, th in tr.poses]
        clip(f"robots/{r}", [_track("position", "vector3", frames, pos),
                             _track("quaternion", "quaternion", frames, quat)])
        if tr.references is not None:
            refs = tr.references.copy()
            finite = np.all(np.isfinite(refs), axis=1)
            if finite.any():
                refs[~finite] = refs[np.argmax(finite)]
                clip(f"reference/{r}", [_track("position", "vector3", frames,
                                               [[float(x), float(y), 0.004] for x, y in refs])])
        if len(tr.mpc_t):
            n_beads = max(len(p) for p in tr.mpc_points)
            keys: list[list[float]] = [[] for _ in range(n_beads)]
            vals: list[list[list[float]]] = [[] for _ in range(n_beads)]
            previous = None
            for tj, pts in zip(tr.mpc_t, tr.mpc_points, strict=True):
                f = (float(tj) - t0) * fps
                padded = np.vstack([pts, np.repeat(pts[-1:], n_beads - len(pts), axis=0)])
                for k in range(n_beads):
                    if previous is not None and f - _EPS_FRAMES > (keys[k][-1] if keys[k] else -math.inf):
                        keys[k].append(f - _EPS_FRAMES)
                        vals[k].append(previous[k])
                    keys[k].append(max(f, 0.0))
                    vals[k].append([float(padded[k, 0]), float(padded[k, 1]), 0.003])
                previous = [vals[k][-1] for k in range(n_beads)]
            for k in range(n_beads):
                clip(f"mpc/{r}/p{k}", [_track("position", "vector3", keys[k], vals[k])])
    if len(timeline.plans) > 1:
        last = float(len(frames) - 1)
        for i, (tp, _) in enumerate(timeline.plans):
            start = max((tp - t0) * fps, 0.0)
            end = (timeline.plans[i + 1][0] - t0) * fps if i + 1 < len(timeline.plans) else math.inf
            on, off = [1.0, 1.0, 1.0], [HIDDEN_SCALE] * 3
            ks, vs = [0.0], [on if start <= 0 else off]
            if start > 0:
                ks += [max(start - _EPS_FRAMES, 0.0), start]
                vs += [off, on]
            if end < last:
                ks += [end - _EPS_FRAMES, end]
                vs += [on, off]
            clip(f"plans/p{i}", [_track("scale", "vector3", ks, vs)])
    return anim


def draw_replay(vis: meshcat.Visualizer, timeline: Timeline, *, model: mujoco.MjModel | None = None,
                play: bool = False) -> SceneBuilder:
    """Draw a run's scene into ``vis`` and load its animation (paused at t₀ unless ``play``).

    ``model``: the compiled arena to read the robots' geometry from; default rebuilt from the timeline's
    workspace and robots with the packaged ``models/elisa3.xml``.
    """
    scene = SceneBuilder(vis, timeline.workspace, timeline.robots, model=model)
    scene.draw_static()
    root = vis[ROOT]
    for r in timeline.robots:
        tr = timeline.tracks[r]
        colour = scene.colour(r)
        x, y, th = tr.poses[0]
        root[f"robots/{r}"].set_transform(pose_matrix(x, y, th))
        step = max(1, math.ceil(len(tr.samples) / MAX_TRAIL_POINTS))
        trail = tr.samples[::step, 1:3]
        if len(trail) >= 2:
            root[f"trail/{r}"].set_object(mg.Line(polyline(trail, 0.001), mg.LineBasicMaterial(color=colour)))
        if tr.references is not None:
            scene.draw_markers(r)
            root[f"reference/{r}"].set_property("visible", True)
            first = tr.references[np.all(np.isfinite(tr.references), axis=1)]
            if len(first):
                root[f"reference/{r}"].set_transform(pose_matrix(first[0, 0], first[0, 1], 0.0, 0.004))
        if len(tr.mpc_t):
            n_beads = max(len(p) for p in tr.mpc_points)
            current = tr.mpc_at(float(timeline.times[0]))
            pts = current if current is not None else tr.mpc_points[0]
            radius = 0.0035 * max(scene.span / 0.75, 0.5)
            for k in range(n_beads):
                node = root[f"mpc/{r}/p{k}"]
                node.set_object(mg.Sphere(radius), mg.MeshLambertMaterial(color=colour, opacity=0.8))
                p = pts[min(k, len(pts) - 1)]
                node.set_transform(pose_matrix(p[0], p[1], 0.0, 0.003))
    for i, (_, paths) in enumerate(timeline.plans):
        for r, cells in paths.items():
            if r in timeline.robots:
                scene.draw_plan(r, [c for c in cells if c in timeline.workspace], path=f"plans/p{i}/{r}")
        if i > 0:
            root[f"plans/p{i}"].set_transform(np.diag([HIDDEN_SCALE, HIDDEN_SCALE, HIDDEN_SCALE, 1.0]))
    vis.set_animation(build_animation(scene, timeline), play=play, repetitions=1)
    return scene


class Replay:
    """A run replayed in a meshcat server of its own (``hiercon view RUN_DIR``).

    Args:
        run: a run directory or a :class:`RunLog`.
        fps: frames per second of run time for the animation.
        source: pose source (``"auto"``, ``"true"``, ``"observed"``, ``"estimate"``).
        server: draw into this server (not closed by :meth:`close`); default a new one.

    Raises:
        ValueError / FileNotFoundError: as :func:`hiercon_mj.viz.timeline.load_timeline`.
        ViewerError: the server could not be started.
    """

    def __init__(self, run: RunLog | str | Path, *, fps: float = 30.0, source: str = "auto",
                 server: MeshcatServer | None = None) -> None:
        self.timeline = load_timeline(run, fps=fps, source=source)
        self._own = server is None
        self.server = server if server is not None else MeshcatServer()
        try:
            self._window = self.server.window(timeout_ms=30000)
            self.vis = meshcat.Visualizer(window=self._window)
            with self._window.batch():
                self.scene = draw_replay(self.vis, self.timeline)
        except BaseException:
            if self._own:
                self.server.close()
            raise

    @property
    def url(self) -> str:
        return self.server.web_url

    def static_html(self) -> str:
        """The scene and its animation as one self-contained HTML page, with the colour legend."""
        page = self.vis.static_html()
        legend = legend_html(self.timeline.workspace, self.timeline.robots)
        at = page.rfind("</body>")
        return page[:at] + legend + page[at:] if at >= 0 else page + legend

    def close(self) -> None:
        self._window.close()
        if self._own:
            self.server.close()

    def __enter__(self) -> Replay:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def export_html(run: RunLog | str | Path, out: str | Path, *, fps: float = 30.0, source: str = "auto") -> Path:
    """Write the replay of ``run`` as one self-contained HTML file ``out`` (meshcat's ``static_html``)."""
    path = Path(out)
    with Replay(run, fps=fps, source=source) as rep:
        html = rep.static_html()
    path.write_text(html, encoding="utf-8")
    return path
