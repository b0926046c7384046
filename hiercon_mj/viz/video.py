"""Offscreen MuJoCo rendering of a recorded run to MP4 (ffmpeg) or GIF (pillow), headless.

The arena is rebuilt from the log's ``/run/info`` (cells, robots) with :func:`hiercon_mj.sim.build_arena`
and the packaged ``models/elisa3.xml``; at each frame every robot's free joint is set to its logged pose
(:mod:`hiercon_mj.viz.timeline`: true pose, else observed, else estimate), ``mj_forward`` places the
bodies, and :class:`mujoco.Renderer` draws the ``overview`` camera (straight down, framing the workspace).
Overlays drawn into the scene: each robot's tracking reference (a sphere), MPC prediction (small
beads) and a disc on its top plate, in the robot's colour. Annotations drawn on each image: the run
time, each cell's name (at the cell's upper-left corner, projected with the camera's pinhole model), and
a legend of the label and robot colours — one palette with the report figures and the 3-D scene
(:mod:`hiercon_mj.palette`).
Wheels are shown at their rest angle (the log has no wheel angles).

Rendering needs an OpenGL context: ``MUJOCO_GL=egl`` (or ``osmesa``) must be set before MuJoCo is first
imported. ``hiercon video`` takes care of it (it re-runs itself in a child process with ``MUJOCO_GL=egl``
when the variable is unset); library callers set it themselves.

Encoding: ``.mp4`` pipes raw RGB frames into ``ffmpeg -c:v libx264 -pix_fmt yuv420p`` (width and height
rounded down to even numbers). The ffmpeg binary is the one shipped by the ``imageio-ffmpeg`` wheel (a
dependency: no system package needed), else ``ffmpeg`` on PATH, else ``$IMAGEIO_FFMPEG_EXE``; if none is
found or it fails, the video is written as a GIF next to the
requested path (``.gif``) with pillow, and the result says so. ``.gif`` asks for a GIF directly.
"""

from __future__ import annotations

import dataclasses
import math
import shutil
import subprocess
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import mujoco
import numpy as np

from hiercon_mj import palette
from hiercon_mj.runtime.log import RunLog
from hiercon_mj.viz.timeline import Timeline, load_timeline

#: Default frame size [px] (16:9, the overview camera's aspect).
DEFAULT_SIZE = (960, 540)
_OVERLAY_Z = 0.003
#: Height of the robot's colour disc [m]: just above the Elisa-3's top plate (models/elisa3.xml `top`, 32.5 mm).
_TAG_Z = 0.0335


@dataclasses.dataclass(frozen=True)
class VideoResult:
    """What :func:`render_video` wrote: ``path``, ``format`` ("mp4"/"gif"), ``frames``, ``fps``, size,
    ``wall_s`` (render + encode), and ``note`` (why a GIF was written instead of an MP4, else "")."""

    path: Path
    format: str
    frames: int
    fps: float
    width: int
    height: int
    wall_s: float
    note: str = ""


class FrameRenderer:
    """Renders frames of a :class:`Timeline` with MuJoCo (see the module docstring).

    Args:
        timeline: the run on its frame clock.
        width, height: frame size [px] (at most the arena's offscreen buffer, 1920 × 1080).
        camera: camera name of the arena (``"overview"`` or ``"perspective"``).
        overlays: draw references and MPC predictions.
        annotations: draw the time, cell names and the colour legend on the image (default: as ``overlays``).
        shadows: render shadows (off by default: in a top-down view they add little, and with software
            EGL they cost ~5x the frame time).

    Raises:
        ValueError: bad size or unknown camera.
        RuntimeError: no OpenGL context (MuJoCo's message; set ``MUJOCO_GL=egl``).
    """

    def __init__(self, timeline: Timeline, *, width: int = DEFAULT_SIZE[0], height: int = DEFAULT_SIZE[1],
                 camera: str = "overview", overlays: bool = True, annotations: bool | None = None,
                 shadows: bool = False) -> None:
        from dm_control import mjcf

        from hiercon_mj.sim.arena import build_arena

        if not (isinstance(width, int) and isinstance(height, int) and 16 <= width <= 1920 and 16 <= height <= 1080):
            raise ValueError(f"frame size must be integers in [16, 1920] x [16, 1080], got {width!r} x {height!r}")
        self.timeline = timeline
        poses = {r: tuple(float(v) for v in timeline.tracks[r].poses[0]) for r in timeline.robots}
        arena = build_arena(timeline.workspace, list(timeline.robots), poses=poses)
        self.physics = mjcf.Physics.from_mjcf_model(arena)
        self.model: mujoco.MjModel = self.physics.model.ptr
        self.data: mujoco.MjData = self.physics.data.ptr
        cam = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        if cam < 0:
            raise ValueError(f"unknown camera {camera!r}; the arena has 'overview' and 'perspective'")
        self.camera = camera
        self.overlays = overlays
        self.annotations = overlays if annotations is None else bool(annotations)
        self._cam_id = cam
        self.shadows = shadows
        self.width, self.height = width, height
        self._qpos_adr = {}
        for r in timeline.robots:
            bid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, f"{r}/")
            jid = int(self.model.body_jntadr[bid])
            if jid < 0 or self.model.jnt_type[jid] != mujoco.mjtJoint.mjJNT_FREE:
                raise ValueError(f"robot {r!r} has no free joint in the arena")
            self._qpos_adr[r] = int(self.model.jnt_qposadr[jid])
        self._z0 = {r: float(self.data.qpos[a + 2]) for r, a in self._qpos_adr.items()}
        self._renderer = mujoco.Renderer(self.model, height=height, width=width,
                                         max_geom=self.model.ngeom + 64 * len(timeline.robots) + 64)

    def set_frame(self, k: int) -> None:
        """Put every robot at its pose of frame ``k`` and run ``mj_forward``."""
        for r, adr in self._qpos_adr.items():
            x, y, th = self.timeline.tracks[r].poses[k]
            self.data.qpos[adr : adr + 3] = (x, y, self._z0[r])
            self.data.qpos[adr + 3 : adr + 7] = (math.cos(th / 2), 0.0, 0.0, math.sin(th / 2))
        self.data.qvel[:] = 0.0
        mujoco.mj_forward(self.model, self.data)

    def render(self, k: int) -> np.ndarray:
        """``(height, width, 3)`` uint8 RGB image of frame ``k``."""
        self.set_frame(k)
        self._renderer.update_scene(self.data, camera=self.camera)
        self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = self.shadows
        if self.overlays:
            self._draw_overlays(k)
        img = self._renderer.render().copy()
        if self.annotations:
            img = self._annotate(img, k)
        return img

    def project(self, x: float, y: float, z: float = 0.0) -> tuple[float, float]:
        """Pixel (column, row) of the world point (x, y, z) [m] in this renderer's camera (pinhole, MuJoCo's
        vertical field of view; valid after :meth:`set_frame`)."""
        cam = self._cam_id
        pos = np.asarray(self.data.cam_xpos[cam], dtype=float)
        rot = np.asarray(self.data.cam_xmat[cam], dtype=float).reshape(3, 3)  # columns: camera x, y, z in world
        pc = rot.T @ (np.array([x, y, z], dtype=float) - pos)
        f = (self.height / 2) / math.tan(math.radians(float(self.model.cam_fovy[cam])) / 2)
        depth = max(-pc[2], 1e-9)  # the camera looks along its -z
        return self.width / 2 + f * pc[0] / depth, self.height / 2 - f * pc[1] / depth

    def _annotate(self, img: np.ndarray, k: int) -> np.ndarray:
        """Time, cell names and the colour legend, drawn with pillow (sizes scale with the frame height)."""
        from PIL import Image, ImageDraw, ImageFont

        tl = self.timeline
        im = Image.fromarray(img)
        draw = ImageDraw.Draw(im, "RGBA")
        size = max(8, int(round(self.height / 36)))
        font = ImageFont.load_default(size=size)
        small = ImageFont.load_default(size=max(7, int(round(size * 0.8))))
        for c in tl.workspace.cells:
            x0, y0 = float(c.vertices[:, 0].min()), float(c.vertices[:, 1].max())
            u, v = self.project(x0 + 0.01, y0 - 0.01, 0.001)
            draw.text((u, v), c.name, fill=(40, 40, 40, 230), font=small)
        pad = max(2, size // 3)
        draw.rectangle((0, 0, int(size * 6.5), size + 2 * pad), fill=(255, 255, 255, 200))
        draw.text((pad, pad), f"t = {float(tl.times[k]):6.1f} s", fill=(0, 0, 0, 255), font=font)
        colours = palette.label_colours(tl.workspace.labels)
        entries = [(colours[lab], f"{palette.label_text(lab)} cell") for lab in sorted(tl.workspace.labels)]
        entries += [(palette.robot_colour(i), r) for i, r in enumerate(tl.robots)]
        if entries:
            line = size + pad
            w = int(size * 7.5)
            x1 = self.width - w - pad
            draw.rectangle((x1 - pad, pad, self.width - pad, pad + line * len(entries) + pad),
                           fill=(255, 255, 255, 200))
            for i, (col, text) in enumerate(entries):
                yy = 2 * pad + i * line
                draw.rectangle((x1, yy, x1 + size, yy + size), fill=(*palette.rgb8(col), 255))
                draw.text((x1 + size + pad, yy), text, fill=(0, 0, 0, 255), font=small)
        return np.asarray(im.convert("RGB"))

    def frames(self) -> Iterator[np.ndarray]:
        for k in range(len(self.timeline.times)):
            yield self.render(k)

    def _add_sphere(self, pos: tuple[float, float, float], radius: float, rgba: np.ndarray) -> None:
        scene = self._renderer.scene
        if scene.ngeom >= scene.maxgeom:
            return
        mujoco.mjv_initGeom(scene.geoms[scene.ngeom], mujoco.mjtGeom.mjGEOM_SPHERE,
                            np.array([radius, radius, radius]), np.asarray(pos, dtype=float),
                            np.eye(3).ravel(), rgba.astype(np.float32))
        scene.ngeom += 1

    def _draw_overlays(self, k: int) -> None:
        t = float(self.timeline.times[k])
        xmin, ymin, xmax, ymax = self.timeline.workspace.bounds
        scale = max(max(xmax - xmin, ymax - ymin) / 0.75, 0.5)
        for i, r in enumerate(self.timeline.robots):
            rgb = np.array(palette.rgba(palette.robot_colour(i))[:3])
            tr = self.timeline.tracks[r]
            pts = tr.mpc_at(t)
            if pts is not None:
                for p in pts:
                    if np.all(np.isfinite(p)):
                        self._add_sphere((float(p[0]), float(p[1]), _OVERLAY_Z), 0.003 * scale, np.append(rgb, 0.7))
            # A disc in the robot's colour on its top plate: the robots share one model, this tells them apart.
            x, y, _ = tr.poses[k]
            scene = self._renderer.scene
            if scene.ngeom < scene.maxgeom:
                mujoco.mjv_initGeom(scene.geoms[scene.ngeom], mujoco.mjtGeom.mjGEOM_CYLINDER,
                                    np.array([0.013, 0.0006, 0.0]), np.array([float(x), float(y), _TAG_Z]),
                                    np.eye(3).ravel(), np.append(rgb, 1.0).astype(np.float32))
                scene.ngeom += 1
            if tr.references is not None and np.all(np.isfinite(tr.references[k])):
                x, y = tr.references[k]
                self._add_sphere((float(x), float(y), _OVERLAY_Z + 0.001), 0.005 * scale, np.append(rgb, 1.0))

    def close(self) -> None:
        self._renderer.close()

    def __enter__(self) -> FrameRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def ffmpeg_executable() -> str | None:
    """Path of an ffmpeg binary: ``imageio-ffmpeg``'s own (``$IMAGEIO_FFMPEG_EXE`` if set), else ``ffmpeg`` on
    PATH; None when there is none."""
    try:
        import imageio_ffmpeg

        return str(imageio_ffmpeg.get_ffmpeg_exe())
    except (ImportError, RuntimeError):  # not installed, or its binary is missing for this platform
        return shutil.which("ffmpeg")


def _encode_mp4(frames: Iterator[np.ndarray], path: Path, *, fps: float, width: int, height: int) -> int:
    """Pipe frames into ffmpeg (libx264, yuv420p); returns the frame count. Raises RuntimeError on failure."""
    ffmpeg = ffmpeg_executable()
    if ffmpeg is None:
        raise RuntimeError("no ffmpeg: neither the imageio-ffmpeg package nor an ffmpeg on PATH")
    w, h = width - width % 2, height - height % 2
    cmd = [ffmpeg, "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{w}x{h}",
           "-r", f"{fps:g}", "-i", "-", "-an", "-c:v", "libx264", "-pix_fmt", "yuv420p", "-movflags", "+faststart",
           str(path)]
    proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stderr=subprocess.PIPE)
    n = 0
    try:
        for f in frames:
            proc.stdin.write(np.ascontiguousarray(f[:h, :w]).tobytes())  # type: ignore[union-attr]
            n += 1
        proc.stdin.close()  # type: ignore[union-attr]
    except BrokenPipeError:
        pass
    err = proc.stderr.read().decode("utf-8", "replace") if proc.stderr else ""  # type: ignore[union-attr]
    code = proc.wait()
    if code != 0:
        raise RuntimeError(f"ffmpeg failed (exit status {code}): {err.strip()[-500:]}")
    return n


def _encode_gif(frames: Iterator[np.ndarray], path: Path, *, fps: float) -> int:
    from PIL import Image

    images = [Image.fromarray(f).convert("P", palette=Image.Palette.ADAPTIVE, colors=128) for f in frames]
    if not images:
        raise ValueError("no frames to write")
    images[0].save(path, save_all=True, append_images=images[1:], duration=max(int(round(1000 / fps)), 20),
                   loop=0, optimize=False)
    return len(images)


def render_video(run: RunLog | str | Path, out: str | Path | None = None, *, fps: float = 30.0,
                 width: int = DEFAULT_SIZE[0], height: int = DEFAULT_SIZE[1], source: str = "auto",
                 camera: str = "overview", speed: float = 1.0, shadows: bool = False,
                 progress: Callable[[int, int], None] | None = None) -> VideoResult:
    """Render a run to ``out`` (default ``RUN_DIR/video.mp4``); see the module docstring.

    Args:
        run: a run directory or a :class:`RunLog`.
        out: ``.mp4`` or ``.gif`` path.
        fps: frames per second of the video (> 0).
        width, height: frame size [px].
        source: pose source (``"auto"``, ``"true"``, ``"observed"``, ``"estimate"``).
        camera: ``"overview"`` (top-down) or ``"perspective"``.
        speed: run seconds per video second (> 0; 2 plays the run twice as fast).
        shadows: render shadows (slower).
        progress: called as ``progress(frames_done, frames_total)`` after each frame.

    Raises:
        ValueError: bad arguments or output suffix; the run's errors (see :func:`load_timeline`).
        RuntimeError: no OpenGL context.
    """
    if not (isinstance(speed, int | float) and speed > 0 and math.isfinite(speed)):
        raise ValueError(f"`speed` must be a positive number, got {speed!r}")
    if not (isinstance(fps, int | float) and fps > 0 and math.isfinite(fps)):
        raise ValueError(f"`fps` must be a positive number, got {fps!r}")
    t0 = time.perf_counter()
    timeline = load_timeline(run, fps=fps / speed, source=source)
    if out is None:
        base = run.path if isinstance(run, RunLog) else Path(run)
        out = (base if base.is_dir() else base.parent) / "video.mp4"
    path = Path(out)
    suffix = path.suffix.lower()
    if suffix not in (".mp4", ".gif"):
        raise ValueError(f"video output must end in .mp4 or .gif, got {str(path)!r}")
    note = ""
    total = len(timeline.times)

    def frames(fr: FrameRenderer) -> Iterator[np.ndarray]:
        for k, frame in enumerate(fr.frames()):
            yield frame
            if progress is not None:
                progress(k + 1, total)

    with FrameRenderer(timeline, width=width, height=height, camera=camera, shadows=shadows) as fr:
        if suffix == ".mp4":
            try:
                n = _encode_mp4(frames(fr), path, fps=fps, width=width, height=height)
                return VideoResult(path, "mp4", n, float(fps), width - width % 2, height - height % 2,
                                   time.perf_counter() - t0)
            except RuntimeError as exc:
                note = f"MP4 not written ({exc}); wrote a GIF instead"
                path.unlink(missing_ok=True)
                path = path.with_suffix(".gif")
        n = _encode_gif(frames(fr), path, fps=fps)
    return VideoResult(path, "gif", n, float(fps), width, height, time.perf_counter() - t0, note)
