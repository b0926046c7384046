"""Sim-to-real comparison: a recorded run against the same run in simulation (ideal, nominal, calibrated).

Two views of the gap, per simulation *face* (``ideal`` = exact unicycles, ``nominal`` = MuJoCo with the
nominal robot, ``calibrated`` = MuJoCo with a calibrated preset):

* **Open-loop command replay** — the recorded wheel commands, at their recorded times, sent to the face
  from the recorded start pose (:class:`~hiercon_mj.experiments.replay.Replayer`, one segment, noise-free
  knobs): the pose error ‖p_recorded − p_sim‖ over time says how well the face predicts the robot's
  motion under the same inputs. Optionally also re-anchored every ``segment_s`` (MuJoCo faces only),
  which measures the short-horizon prediction error without the drift.
* **Closed-loop re-run** — the recorded experiment (its ``config.toml``: same workspace, spec, plan,
  gains, seed, laps/duration) run through the whole hierarchy on the face: contract verdicts and
  margins, specification, completion time, tracking error, compared with the recorded ``summary.json``.

:func:`compare_run` writes ``comparison.json``, ``report.md`` and ``figures/`` (pose error over time,
margins per face).
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hiercon_mj.errors import ConfigError
from hiercon_mj.experiments.replay import ReplayData, Replayer, load_replay_data
from hiercon_mj.runtime.log import RunLog, read_run

FACES: tuple[str, ...] = ("ideal", "nominal", "calibrated")
_CONTRACTS = ("P1", "P2", "P3")

#: For :func:`compare_run`'s progress, the work is counted in simulated seconds of a closed-loop run
#: (planner, MPC, tracker, MuJoCo); an open-loop replay's simulated second costs about REPLAY_COST of one,
#: and a calibration replays the log about CALIBRATION_REPLAYS times (measured: 116 replays).
REPLAY_COST = 0.25
CALIBRATION_REPLAYS = 110

#: ``progress(done, total, stage)``: work done and the (estimated) total, in closed-loop simulated seconds.
CompareProgress = Callable[[float, float, str], None]


def _noise_free(knobs: Any) -> Any:
    return knobs.replace(motor_noise=0.0, pose_noise=0.0, pose_heading_noise=0.0, pose_dropout=0.0,
                         odometry_noise=0.0, speed_noise=0.0)


def _ideal_driver(data: ReplayData, run: RunLog) -> Any:
    from hiercon_mj.drivers.ideal import IdealDriver

    tracking = (run.config or {}).get("tracking") or {}
    return IdealDriver([data.robot], wheel_base=float(run.info.get("wheel_base") or tracking.get("wheel_base", 0.041)),
                       wheel_speed_max=float(tracking.get("wheel_speed_max", 0.6)),
                       observation_period=data.sim.observation_period, command_period=data.sim.command_period,
                       integration_step=data.sim.timestep)


@dataclasses.dataclass
class ReplayGap:
    """Open-loop replay of one robot on one face: ``t (M,)``, ``error (M,)`` position error [m],
    ``heading_error (M,)`` [rad]; summary numbers in ``stats``."""

    face: str
    robot: str
    t: np.ndarray
    error: np.ndarray
    heading_error: np.ndarray
    stats: dict[str, float]


def replay_gap(data: ReplayData, face: str, knobs: Any | None, run: RunLog, *,
               segment_s: float | None = None) -> ReplayGap:
    """The pose gap of ``face`` replaying ``data``'s commands (``knobs`` for MuJoCo faces)."""
    from hiercon_mj.drivers.base import wrap_angle

    if face == "ideal":
        rep = Replayer(data, segment_s=math.inf)
        drv = _ideal_driver(data, run)
        try:
            sim = rep.run_driver(drv)
        finally:
            drv.close()
    else:
        rep = Replayer(data, segment_s=math.inf)
        sim = rep.run(_noise_free(knobs))
        rep.close()
    err = np.linalg.norm(data.obs[:, :2] - sim.pose[:, :2], axis=1)
    herr = np.abs(wrap_angle(data.obs[:, 2] - sim.pose[:, 2]))
    ok = data.valid & np.isfinite(err)
    stats = {
        "rms_m": float(np.sqrt(np.mean(err[ok] ** 2))) if ok.any() else math.nan,
        "max_m": float(err[ok].max()) if ok.any() else math.nan,
        "final_m": float(err[ok][-1]) if ok.any() else math.nan,
        "heading_rms_rad": float(np.sqrt(np.mean(herr[ok] ** 2))) if ok.any() else math.nan,
    }
    if segment_s is not None and face != "ideal":
        seg_rep = Replayer(data, segment_s=segment_s)
        seg = seg_rep.run(_noise_free(knobs))
        seg_rep.close()
        e2 = np.linalg.norm(data.obs[:, :2] - seg.pose[:, :2], axis=1)
        ok2 = data.valid & np.isfinite(e2)
        stats["segment_rms_m"] = float(np.sqrt(np.mean(e2[ok2] ** 2))) if ok2.any() else math.nan
    return ReplayGap(face, data.robot, data.t_obs, err, herr, stats)


def summary_digest(summary: Mapping[str, Any] | None) -> dict[str, Any]:
    """The compared numbers of a ``summary.json``: spec, verdict, laps, completion time, contracts, tracking."""
    if not summary:
        return {}
    m = summary.get("metrics") or {}
    c = summary.get("contracts") or {}
    lap_times = m.get("lap_times_s") or []
    out: dict[str, Any] = {
        "verdict": summary.get("verdict"),
        "spec_satisfied": summary.get("spec_satisfied"),
        "laps_completed": summary.get("laps_completed"),
        "steps_completed": summary.get("steps_completed"),
        "replans": len(summary.get("replans") or []),
        "completion_s": float(lap_times[-1]) if lap_times else None,
        "sim_s": m.get("sim_s"),
        "tracking_rms_m": m.get("tracking_rms_m"),
        "tracking_max_m": m.get("tracking_max_m"),
        "reference_rms_m": m.get("reference_rms_m"),
    }
    for name in _CONTRACTS:
        v = c.get(name) or {}
        out[f"{name}.holds"] = v.get("holds")
        out[f"{name}.margin"] = v.get("margin")
        out[f"{name}.first_violation_s"] = v.get("first_violation_s")
    blame = c.get("blame") or {}
    out["blame"] = blame.get("contract")
    return out


def _face_experiment(run: RunLog, face: str, presets: Mapping[str, str] | None) -> Any:
    from hiercon_mj.experiment import experiment_from_dict

    if not run.config or "robots" not in run.config:
        raise ConfigError(f"run {str(run.path)!r} has no resolved experiment in config.toml")
    data = json.loads(json.dumps(run.config))
    data.pop("run_options", None)
    data.setdefault("run", {})
    data["run"]["driver"] = "ideal" if face == "ideal" else "mujoco"
    data["run"]["status_period"] = 0.0
    data.setdefault("sim", {})
    data["sim"]["preset"] = "nominal"
    for r in data["robots"]:
        r["preset"] = (presets or {}).get(r["name"]) if face == "calibrated" else None
        if r["preset"] is None:
            r.pop("preset")
    return experiment_from_dict(data)


@dataclasses.dataclass
class Comparison:
    """Everything :func:`compare_run` found (also written as ``comparison.json``)."""

    source: str
    robots: list[str]
    presets: dict[str, str]
    replay: dict[str, dict[str, dict[str, float]]]  # face → robot → stats
    recorded: dict[str, Any]
    closed_loop: dict[str, dict[str, Any]]  # face → digest
    differences: dict[str, dict[str, Any]]  # face → {key: face − recorded}
    notes: list[str]
    figures: dict[str, str]

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _difference(face: Mapping[str, Any], rec: Mapping[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in face.items():
        r = rec.get(k)
        if isinstance(v, bool) or isinstance(r, bool):
            out[k] = "same" if v == r else f"{r} → {v}"
        elif isinstance(v, int | float) and isinstance(r, int | float):
            out[k] = float(v) - float(r)
        elif v != r:
            out[k] = f"{r} → {v}"
    return out


def resolve_calibration(run: RunLog, out_dir: Path, *, preset: str | None, calibrate_missing: bool = True,
                        calibrate_options: Mapping[str, Any] | None = None,
                        progress: Callable[[str, float], None] | None = None) -> tuple[dict[str, str], list[str]]:
    """robot → calibrated preset file: ``preset`` for every robot when given (a name is written to a file),
    else ``LOG/calibration/<robot>/preset.toml`` when present, else a fresh calibration into ``out_dir``
    (``progress(robot, fraction)`` follows it)."""
    from hiercon_mj.sim import resolve_preset, save_preset

    notes: list[str] = []
    out: dict[str, str] = {}
    for robot in run.robots:
        if preset is not None:
            if preset.endswith(".toml"):
                out[robot] = str(Path(preset).resolve())
            else:
                path = out_dir / f"preset_{preset}.toml"
                path.parent.mkdir(parents=True, exist_ok=True)
                save_preset(resolve_preset(preset), path, comment=f"named preset {preset!r}")
                out[robot] = str(path.resolve())
            continue
        existing = run.path / "calibration" / robot / "preset.toml"
        if existing.is_file():
            out[robot] = str(existing.resolve())
            notes.append(f"{robot}: calibrated preset from {existing}")
            continue
        if not calibrate_missing:
            continue
        from hiercon_mj.experiments.calibrate import calibrate, write_calibration

        options = dict(calibrate_options or {})
        if progress is not None:
            options["progress"] = lambda f, _stage, robot=robot: progress(robot, f)
        try:
            res = calibrate(load_replay_data(run, robot), **options)
        except ConfigError as exc:
            notes.append(f"{robot}: not calibrated, so no calibrated face: {exc}")
            continue
        paths = write_calibration(res, out_dir / "calibration" / robot, source=str(run.path))
        out[robot] = str(paths["preset"].resolve())
        notes.append(f"{robot}: calibrated now (pose RMS {res.rms_nominal * 1e3:.2f} → {res.rms_fit * 1e3:.2f} mm)")
    return out, notes


def compare_run(
    log: str | Path,
    out_dir: str | Path,
    *,
    preset: str | None = None,
    faces: Sequence[str] = FACES,
    closed_loop: bool = True,
    segment_s: float | None = 2.0,
    calibrate_options: Mapping[str, Any] | None = None,
    progress: CompareProgress | None = None,
) -> Comparison:
    """Compare a recorded run with its simulation on each face; write the report into ``out_dir``.

    Args:
        log: run directory or ``log.mcap``.
        preset: the calibrated face's preset (name or ``.toml``) for every robot; default: the run's
            ``calibration/<robot>/preset.toml``, else a calibration made now.
        faces: any of ``ideal``, ``nominal``, ``calibrated``.
        closed_loop: also re-run the experiment on each face (needs the run's ``config.toml``).
        segment_s: also report the re-anchored replay error with this segment length (None: skip).
        progress: called as ``progress(done, total, stage)`` as the work goes on (a calibration made now,
            the replays, the closed-loop re-runs), counted in simulated seconds of a closed-loop run
            (:data:`REPLAY_COST`, :data:`CALIBRATION_REPLAYS`); ``total`` is known from the first call on.

    Raises:
        ConfigError: an unknown face; a log without commands/observations; FileNotFoundError: no log.
    """
    from hiercon_mj.sim import load_preset
    from hiercon_mj.sim import preset as named_preset

    bad = [f for f in faces if f not in FACES]
    if bad:
        raise ConfigError(f"unknown comparison face {bad[0]!r}; faces: {', '.join(FACES)}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    run = read_run(log)
    if not run.robots:
        raise ConfigError(f"run {str(run.path)!r} holds no robot data (a truncated log, or a run stopped before "
                          "its first message): nothing to compare")
    notes: list[str] = []
    datas = {robot: load_replay_data(run, robot) for robot in run.robots}
    work = _Work(progress, run, datas, faces, preset=preset, closed_loop=closed_loop, segment_s=segment_s)
    presets: dict[str, str] = {}
    if "calibrated" in faces:
        presets, n = resolve_calibration(run, out, preset=preset, calibrate_options=calibrate_options,
                                         progress=work.calibration)
        notes += n
    replay: dict[str, dict[str, dict[str, float]]] = {f: {} for f in faces}
    gaps: list[ReplayGap] = []
    for robot in run.robots:
        data = datas[robot]
        for face in faces:
            work.start(f"replay {face} {robot}", work.replay_cost(data, face))
            if face == "calibrated" and robot not in presets:
                continue
            knobs = None
            if face == "nominal":
                knobs = named_preset("nominal")
            elif face == "calibrated":
                knobs = load_preset(presets[robot])
            g = replay_gap(data, face, knobs, run, segment_s=segment_s)
            gaps.append(g)
            replay[face][robot] = g.stats
    recorded = summary_digest(run.summary)
    if not recorded:
        notes.append("the recorded run has no summary.json (interrupted?): no verdict comparison")
    closed: dict[str, dict[str, Any]] = {}
    diffs: dict[str, dict[str, Any]] = {}
    if closed_loop:
        from hiercon_mj.runtime.runner import run_experiment

        for face in faces:
            work.start(f"closed loop {face}", work.run_s)
            if face == "calibrated" and len(presets) < len(run.robots):
                notes.append("closed loop on the calibrated face skipped: not every robot has a preset")
                continue
            try:
                exp = _face_experiment(run, face, presets)
            except ConfigError as exc:
                notes.append(f"closed loop skipped: {exc}")
                break
            if progress is not None:  # status (and so progress) every half wall second, not written anywhere
                exp = exp.replace(run=dataclasses.replace(exp.run, status_period=0.5))
            rd = out / "runs" / face
            if rd.exists():
                import shutil

                shutil.rmtree(rd)
            res = run_experiment(exp, out_dir=rd, figures=False, status=lambda _l: None,
                                 progress=None if progress is None else work.closed)
            closed[face] = summary_digest(res.summary)
            if recorded:
                diffs[face] = _difference(closed[face], recorded)
    work.finish()
    figs = _figures(gaps, recorded, closed, out / "figures")
    comp = Comparison(str(log), run.robots, presets, replay, recorded, closed, diffs, notes,
                      {k: str(v) for k, v in figs.items()})
    (out / "comparison.json").write_text(json.dumps(comp.to_json(), indent=2, default=_json), encoding="utf-8")
    _report(out / "report.md", comp, figs)
    return comp


class _Work:
    """:func:`compare_run`'s progress: the total estimated up front, then each part started in order, with
    the calibrations and the closed-loop runs advancing within their part."""

    def __init__(self, progress: CompareProgress | None, run: RunLog, datas: Mapping[str, ReplayData],
                 faces: Sequence[str], *, preset: str | None, closed_loop: bool, segment_s: float | None) -> None:
        self.progress = progress
        self.segment_s = segment_s
        sim_s = ((run.summary or {}).get("metrics") or {}).get("sim_s")
        self.run_s = float(sim_s) if isinstance(sim_s, int | float) and sim_s > 0 else max(
            (d.duration for d in datas.values()), default=0.0)
        need_cal = ("calibrated" in faces and preset is None
                    and [r for r in run.robots if not (run.path / "calibration" / r / "preset.toml").is_file()])
        self.cal = {r: CALIBRATION_REPLAYS * REPLAY_COST * datas[r].duration for r in (need_cal or [])}
        self.total = (sum(self.cal.values()) + sum(self.replay_cost(d, f) for d in datas.values() for f in faces)
                      + (self.run_s * len(faces) if closed_loop else 0.0))
        self.base = 0.0  # work done before the current part
        self.part = sum(self.cal.values())  # the current part's size: first the calibrations
        self.text = ""
        self._emit(0.0, "starting")

    def replay_cost(self, data: ReplayData, face: str) -> float:
        again = self.segment_s is not None and face != "ideal"  # the re-anchored replay
        return REPLAY_COST * data.duration * (2.0 if again else 1.0)

    def _emit(self, done: float, text: str) -> None:
        if self.progress is not None:
            self.progress(min(done, self.total), self.total, text)

    def start(self, text: str, size: float) -> None:
        self.base += self.part
        self.part, self.text = size, text
        self._emit(self.base, text)

    def calibration(self, robot: str, fraction: float) -> None:
        """A calibration made now (the first part, before every :meth:`start`) is ``fraction`` done."""
        if robot in self.cal:
            names = list(self.cal)
            before = sum(self.cal[r] for r in names[:names.index(robot)])
            self._emit(before + fraction * self.cal[robot], f"calibrating {robot}")

    def closed(self, t: float, _t_goal: float | None) -> None:
        self._emit(self.base + min(float(t), self.part), self.text)

    def finish(self) -> None:
        self.base += self.part
        self.part = 0.0
        self._emit(self.total, "done")


def _json(x: Any) -> Any:
    if isinstance(x, np.generic):
        return x.item()
    return str(x)


def _figures(gaps: Sequence[ReplayGap], recorded: Mapping[str, Any], closed: Mapping[str, Mapping[str, Any]],
             out: Path) -> dict[str, Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    figs: dict[str, Path] = {}
    if gaps:
        from hiercon_mj import palette

        faces = list(dict.fromkeys(g.face for g in gaps))
        robots = list(dict.fromkeys(g.robot for g in gaps))
        # one panel per face, each on its own linear scale: the ideal face's drift (hundreds of mm) would
        # flatten a calibrated face's (tenths of a mm) on a shared axis
        fig, axes = plt.subplots(len(faces), 1, figsize=(8, 1.2 + 1.9 * len(faces)), sharex=True, squeeze=False)
        for ax, face in zip(axes[:, 0], faces, strict=True):
            for g in (g for g in gaps if g.face == face):
                ax.plot(g.t, g.error * 1e3, color=palette.robot_colour(robots.index(g.robot)), lw=1.0,
                        label=g.robot)
            ax.set_ylim(bottom=0.0)
            rms = ", ".join(f"{g.robot} {g.stats['rms_m'] * 1e3:.2f} mm" for g in gaps if g.face == face)
            ax.text(0.99, 0.92, f"RMS {rms}", transform=ax.transAxes, ha="right", va="top", fontsize=8,
                    bbox={"boxstyle": "round,pad=0.2", "fc": "white", "ec": "none", "alpha": 0.8})
            ax.set_ylabel(f"{face}\nerror [mm]")
            ax.grid(True, alpha=0.3)
        axes[-1, 0].set_xlabel("t [s]")
        handles, labels = axes[0, 0].get_legend_handles_labels()
        fig.legend(handles, labels, loc="lower center", ncol=min(4, len(labels)), fontsize=8, frameon=False)
        fig.suptitle("open-loop replay of the recorded wheel commands: ‖p_recorded − p_replay‖", fontsize=10)
        fig.tight_layout(rect=(0.0, 0.05, 1.0, 1.0))
        path = out / "pose_error.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        figs["pose_error"] = path
    if closed:
        fig = margins_fig(recorded, closed)
        path = out / "margins.png"
        fig.savefig(path, dpi=110, bbox_inches="tight")
        plt.close(fig)
        figs["margins"] = path
    return figs


def margins_fig(recorded: Mapping[str, Any], closed: Mapping[str, Mapping[str, Any]]) -> Any:
    """``margins.png``'s figure (not saved): each contract's worst margin [mm] in the recorded run and in
    each simulation face's closed-loop re-run, one bar group per contract, one palette series per run
    (:func:`hiercon_mj.palette.series_style`: no goal green / danger red), each bar labelled with its
    value (equal bars stay readable), a dashed zero line (below it: violated)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hiercon_mj import palette

    names = (["recorded"] if recorded else []) + list(closed)
    rows = ([recorded] if recorded else []) + [closed[f] for f in closed]
    fig, ax = plt.subplots(figsize=(8, 4))
    w = 0.8 / max(1, len(names))
    hatches = ("", "//", "..", "xx", "\\\\", "++")
    for i, (n, r) in enumerate(zip(names, rows, strict=True)):
        vals = [r.get(f"{c}.margin") for c in _CONTRACTS]
        vals = [v * 1e3 if isinstance(v, int | float) else np.nan for v in vals]
        bars = ax.bar(np.arange(3) + i * w, vals, width=w, label=n, color=palette.series_style(i)["color"],
                      edgecolor="white", hatch=hatches[i % len(hatches)], lw=0.5)
        ax.bar_label(bars, labels=[f"{v:+.2f}" if np.isfinite(v) else "" for v in vals], fontsize=7, padding=2)
        for bar, v in zip(bars, vals, strict=True):
            if not np.isfinite(v):  # no margin (not checked): say so where the bar would be
                ax.text(bar.get_x() + bar.get_width() / 2, 0.0, "–", ha="center", va="bottom", fontsize=7)
    ax.axhline(0.0, color="k", lw=0.8, ls="--")
    ax.set_xticks(np.arange(3) + w * (len(names) - 1) / 2,
                  [f"{c} ({_LAYER[c]})" for c in _CONTRACTS])
    ax.set_ylabel("worst margin [mm] (< 0: violated)")
    ax.set_title("how close each contract came to failing: recorded run vs simulated re-runs", fontsize=10)
    ax.margins(y=0.15)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    return fig


#: The layer each contract of the margins figure belongs to.
_LAYER = {"P1": "bottom: tracking", "P2": "middle: MPC", "P3": "top: plan"}


def _fmt(v: Any, key: str = "") -> str:
    """A table cell: lengths (keys ending in ``margin`` or ``_m``) in mm, times (``_s``) in s, 2 decimals."""
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int | float) and (key.endswith("margin") or key.endswith("_m")):
        return f"{v * 1e3:+.2f} mm" if key.endswith("margin") else f"{v * 1e3:.2f} mm"
    if isinstance(v, int | float) and key.endswith("_s"):
        return f"{v:.2f} s"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _report(path: Path, comp: Comparison, figs: Mapping[str, Path]) -> None:
    lines = [f"# Sim-to-real comparison of `{comp.source}`", "", "## Open-loop replay of the recorded commands", "",
             "| face | robot | RMS [mm] | max [mm] | final [mm] | heading RMS [rad] | re-anchored RMS [mm] |",
             "|---|---|---|---|---|---|---|"]
    for face, per in comp.replay.items():
        for robot, s in per.items():
            seg = s.get("segment_rms_m")
            lines.append(f"| {face} | {robot} | {s['rms_m'] * 1e3:.2f} | {s['max_m'] * 1e3:.2f} | "
                         f"{s['final_m'] * 1e3:.2f} | {s['heading_rms_rad']:.4f} | "
                         f"{'–' if seg is None else f'{seg * 1e3:.2f}'} |")
    if comp.closed_loop:
        keys = ["verdict", "spec_satisfied", "laps_completed", "completion_s", "P1.holds", "P1.margin",
                "P2.holds", "P2.margin", "P3.holds", "P3.margin", "tracking_rms_m", "blame"]
        cols = (["recorded"] if comp.recorded else []) + list(comp.closed_loop)
        lines += ["", "## Closed-loop re-run of the experiment", "", "| | " + " | ".join(cols) + " |",
                  "|---|" + "---|" * len(cols)]
        rows = ([comp.recorded] if comp.recorded else []) + [comp.closed_loop[c] for c in comp.closed_loop]
        for k in keys:
            lines.append(f"| {k} | " + " | ".join(_fmt(r.get(k), k) for r in rows) + " |")
    if figs:
        lines += ["", "## Figures", ""] + [f"![{n}]({p.relative_to(path.parent).as_posix()})" for n, p in figs.items()]
    if comp.notes:
        lines += ["", "## Notes", ""] + [f"- {n}" for n in comp.notes]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
