"""Held-out robots: draw robots nobody shipped, calibrate each on one seed, run it on another (issue 27 item 6).

``hiercon study sim2real --robots N --seed S`` (:func:`run_sim2real`). Robot k's knobs are drawn from
``numpy.random.default_rng([S, k])`` in the documented ranges (:data:`RANGES`; per wheel where the knob is
per wheel). Each robot

1. drives the calibration manoeuvre on MuJoCo with its (hidden) knobs, seed ``c = 1000 S + 2k`` (its own:
   robots that shared one seed would share one noise and dropout stream, and their fits would err
   together — measured: 6 robots on one seed, the dropout count low by ~2.3 σ on every one), and is fitted
   (:func:`~hiercon_mj.experiments.manoeuvre.calibrate_by_manoeuvre`, wheel map + preset);
2. runs the thesis-mode scenario (``thesis_ch7``, one lap) with seed ``c + 1`` under every compensation
   variant (:data:`VARIANTS`: none, the map, the map + PI wheel loop, latency-aware, both).

Outputs in ``OUT``: ``coverage.parquet`` (robot, knob, truth, status, value, interval, covered),
``runs.parquet`` (robot, variant, P1/P2/P3 margins [m] and verdicts, spec), ``report.md`` (coverage per
knob, the fraction of robots each variant keeps P1–P3 on, every exception) and ``sim2real.png``.

Not in this version: the team scenario of the issue (one robot per run only).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["RANGES", "VARIANTS", "Sim2RealResult", "draw_robot", "run_sim2real"]

#: Documented draw ranges (uniform): per-wheel gain [-], per-wheel deadband [m/s], command latency [s] (whole
#: 10 ms command periods), pose noise [m], heading noise [rad], motor noise [-], dropout [-].
RANGES: dict[str, tuple[float, float]] = {
    "wheel_gain": (0.55, 1.05), "deadband": (0.0, 0.02), "command_latency": (0.0, 0.08),
    "pose_noise": (0.0, 0.002), "pose_heading_noise": (0.0, 0.02), "motor_noise": (0.0, 0.05),
    "pose_dropout": (0.0, 0.01),
}
#: Compensation variants: name → (compensation on, wheel loop, latency-aware).
VARIANTS: dict[str, tuple[bool, str, bool]] = {
    "none": (False, "off", False), "map": (True, "off", False), "map+PI": (True, "pi", False),
    "map+predict": (True, "off", True), "map+PI+predict": (True, "pi", True),
}


def draw_robot(seed: int, k: int) -> Any:
    """Robot ``k``'s hidden :class:`~hiercon_mj.sim.RobotKnobs` (module docstring)."""
    from hiercon_mj.sim import RobotKnobs

    rng = np.random.default_rng([seed, k])

    def u(name: str, n: int | None = None) -> Any:
        lo, hi = RANGES[name]
        return rng.uniform(lo, hi, n) if n else float(rng.uniform(lo, hi))

    gains = u("wheel_gain", 2)
    db = u("deadband", 2)
    lat = round(u("command_latency") / 0.01) * 0.01
    return RobotKnobs(wheel_gain=(float(gains[0]), float(gains[1])), deadband=(float(db[0]), float(db[1])),
                      command_latency=float(lat), pose_noise=u("pose_noise"),
                      pose_heading_noise=u("pose_heading_noise"), motor_noise=u("motor_noise"),
                      pose_dropout=u("pose_dropout"))


@dataclasses.dataclass
class Sim2RealResult:
    """``coverage`` and ``runs`` rows (module docstring), the report's path."""

    coverage: list[dict[str, Any]]
    runs: list[dict[str, Any]]
    report: Path


def _coverage(robot: str, truth: Any, res: Any) -> list[dict[str, Any]]:
    """One row per knob with a truth: status, value, interval, whether the interval holds the truth."""
    want = {"wheel_gain.left": truth.wheel_gain[0], "wheel_gain.right": truth.wheel_gain[1],
            "deadband.left": truth.deadband[0], "deadband.right": truth.deadband[1],
            "command_latency": truth.command_latency, "pose_noise": truth.pose_noise,
            "pose_heading_noise": truth.pose_heading_noise, "pose_dropout": truth.pose_dropout,
            "motor_noise": truth.motor_noise}
    rows = []
    for key, t in want.items():
        f = res.knob_fits.get(key)
        if f is None:
            continue
        lo, hi = f.ci95 if f.ci95 is not None else (None, None)
        if f.status != "fitted":
            covered = None
        elif key.startswith("deadband"):  # the identifiable interval (L_k, L_k+1]; 0 acts as any t <= L_1
            covered = bool((lo < t <= hi + 1e-12) or (lo == 0.0 and t <= hi + 1e-12))
        elif lo is None:  # a whole-period grid value (latency): exact or not
            covered = bool(abs(float(f.value) - t) < 1e-9)
        else:
            covered = bool(lo - 1e-12 <= t <= hi + 1e-12)
        rows.append({"robot": robot, "knob": key, "truth": float(t), "status": f.status,
                     "value": None if f.value is None else float(f.value), "ci95_low": lo, "ci95_high": hi,
                     "covered": covered})
    return rows


def run_sim2real(n: int, seed: int, out: str | Path, *, bootstrap: int = 100,
                 progress: Callable[[str], None] | None = None) -> Sim2RealResult:
    """The study (module docstring). Raises ``ConfigError`` for ``n < 1``."""
    from hiercon_mj.drivers.mujoco import MujocoDriver
    from hiercon_mj.errors import ConfigError
    from hiercon_mj.experiment import apply_overrides, load_experiment
    from hiercon_mj.experiments.manoeuvre import calibrate_by_manoeuvre
    from hiercon_mj.planning.workspace import grid_workspace
    from hiercon_mj.resources import scenario_path
    from hiercon_mj.runtime.runner import run_experiment
    from hiercon_mj.sim import save_preset

    if not (isinstance(n, int) and n >= 1):
        raise ConfigError(f"`--robots` must be a whole number >= 1, got {n!r}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    base = load_experiment(scenario_path("thesis_ch7"))
    coverage: list[dict[str, Any]] = []
    runs: list[dict[str, Any]] = []
    ws = grid_workspace(3, 3, cell_size=0.25)
    for k in range(n):
        name = f"robot{k:02d}"
        truth = draw_robot(seed, k)
        rdir = out / name
        rdir.mkdir(exist_ok=True)
        save_preset(truth, rdir / "truth.toml", comment=f"hidden knobs of {name} (seed {seed})")
        if progress:
            progress(f"{name} ({k + 1}/{n}): calibrating")
        cal_seed = 1000 * seed + 2 * k
        drv = MujocoDriver(ws, ["elisa1"], knobs={"elisa1": truth})
        try:
            _map, res, paths = calibrate_by_manoeuvre(drv, "elisa1", ws, (0.375, 0.375, 0.0), rdir / "calibration",
                                                   seed=cal_seed, bootstrap=bootstrap, latency_max=0.09)
        except ConfigError as exc:
            runs.append({"robot": name, "variant": "calibration", "error": str(exc)})
            continue
        finally:
            drv.close()
        coverage += _coverage(name, truth, res)
        for variant, (comp, loop, predict) in VARIANTS.items():
            if progress:
                progress(f"{name} ({k + 1}/{n}): {variant}")
            over: dict[str, Any] = {"sim.preset": str(rdir / "truth.toml"), "run.seed": cal_seed + 1, "run.laps": 1,
                                    "sim.compensation": [str(paths["compensation"])] if comp else [],
                                    "sim.wheel_loop": loop, "sim.compensation_predict": predict}
            s = run_experiment(apply_overrides(base, over), out_dir=None).summary
            row: dict[str, Any] = {"robot": name, "variant": variant, "spec": bool(s.get("spec_satisfied")),
                                   "error": None}
            for c in ("P1", "P2", "P3"):
                cc = (s.get("contracts") or {}).get(c) or {}
                row[f"{c}_margin_m"] = cc.get("margin")
                row[f"{c}_holds"] = cc.get("holds")
            runs.append(row)
    return Sim2RealResult(coverage, runs, _write(out, coverage, runs, n=n, seed=seed))


def _write(out: Path, coverage: list[dict[str, Any]], runs: list[dict[str, Any]], *, n: int, seed: int) -> Path:
    import pandas as pd

    cov = pd.DataFrame(coverage)
    rr = pd.DataFrame(runs)
    cov.to_parquet(out / "coverage.parquet")
    rr.to_parquet(out / "runs.parquet")
    lines = [f"# Held-out robots: {n} drawn with seed {seed}", "",
             "Robot k calibrated on seed 1000 S + 2k (manoeuvre), run on the next seed (thesis_ch7, one lap).", "",
             "## Interval coverage per knob (fitted knobs only)", "",
             "| knob | fitted | covered | not identifiable / prior |", "|---|---|---|---|"]
    if len(cov):
        for knob, g in cov.groupby("knob", sort=False):
            fitted = g[g.status == "fitted"]
            lines.append(f"| {knob} | {len(fitted)} | {int(fitted.covered.sum())} "
                         f"({100 * fitted.covered.mean() if len(fitted) else math.nan:.0f} %) | "
                         f"{len(g) - len(fitted)} |")
    lines += ["", "## P1–P3 per variant", "", "| variant | runs | P1–P3 hold | worst P1 margin [mm] |",
              "|---|---|---|---|"]
    ok = rr[rr.variant.isin(list(VARIANTS))] if len(rr) else rr
    for variant in VARIANTS:
        g = ok[ok.variant == variant] if len(ok) else ok
        if not len(g):
            continue
        hold = g.P1_holds.astype(bool) & g.P2_holds.astype(bool) & g.P3_holds.astype(bool)
        lines.append(f"| {variant} | {len(g)} | {int(hold.sum())} ({100 * hold.mean():.0f} %) | "
                     f"{1e3 * float(g.P1_margin_m.min()):+.1f} |")
    lines += ["", "## Exceptions", ""]
    for r in runs:
        if r.get("error"):
            lines.append(f"- {r['robot']}: calibration refused: {r['error']}")
        elif not (r.get("P1_holds") and r.get("P2_holds") and r.get("P3_holds")):
            lines.append(f"- {r['robot']} / {r['variant']}: P1 {1e3 * (r.get('P1_margin_m') or math.nan):+.1f} mm, "
                         f"P3 holds {r.get('P3_holds')}")
    report = out / "report.md"
    report.write_text("\n".join(lines) + "\n", encoding="utf-8")
    _figure(out / "sim2real.png", cov, ok)
    return report


def _figure(path: Path, cov: Any, runs: Any) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    if len(cov):
        f = cov[cov.status == "fitted"]
        share = f.groupby("knob", sort=False).covered.mean() * 100
        a.barh(list(share.index), list(share.values), color="#4477aa")
        a.axvline(95, color="k", lw=0.8, ls="--")
    a.set_xlabel("intervals holding the truth [%]")
    a.set_title("coverage per fitted knob")
    for i, variant in enumerate(VARIANTS):
        g = runs[runs.variant == variant] if len(runs) else runs
        if len(g):
            b.scatter(np.full(len(g), i), 1e3 * g.P1_margin_m.astype(float), s=14)
    b.axhline(0, color="k", lw=0.8)
    b.set_xticks(range(len(VARIANTS)), list(VARIANTS), rotation=20, fontsize=8)
    b.set_ylabel("P1 margin [mm] (< 0: violated)")
    b.set_title("held-out robots, run seeds (not the calibration's)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
