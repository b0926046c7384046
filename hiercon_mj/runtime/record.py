"""In-memory signal buffers of one run (what the contract monitors, metrics and figures read).

The run log (:mod:`hiercon_mj.runtime.log`) is the durable record; these buffers hold the same signals as
numpy-friendly lists so the end-of-run verdicts need no second pass over the file.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from hiercon_mj.contracts.monitors import Command, TransitionEpisode


@dataclasses.dataclass
class EpisodeBuilder:
    """The mid-level states realised under one command (becomes a :class:`TransitionEpisode`)."""

    robot: str
    source: str
    target: str
    t: list[float] = dataclasses.field(default_factory=list)
    states: list[np.ndarray] = dataclasses.field(default_factory=list)
    failures: list[tuple[float, str]] = dataclasses.field(default_factory=list)
    end: str = "open"

    def build(self) -> TransitionEpisode:
        states = np.asarray(self.states, dtype=float).reshape(-1, 4)
        return TransitionEpisode(self.robot, self.source, self.target, np.asarray(self.t, dtype=float), states,
                                 self.end, tuple(self.failures))  # type: ignore[arg-type]


@dataclasses.dataclass
class RobotRecord:
    """Signals of one robot (lists of floats; see :meth:`arrays`)."""

    name: str
    # plant samples at every estimator tick: truth (or the estimate when the driver has no truth)
    plant_t: list[float] = dataclasses.field(default_factory=list)
    plant_xy: list[tuple[float, float]] = dataclasses.field(default_factory=list)
    est_xy: list[tuple[float, float]] = dataclasses.field(default_factory=list)
    # tracker ticks
    trk_t: list[float] = dataclasses.field(default_factory=list)
    ref_p: list[tuple[float, float]] = dataclasses.field(default_factory=list)
    ref_dp: list[tuple[float, float]] = dataclasses.field(default_factory=list)
    trk_plant: list[tuple[float, float]] = dataclasses.field(default_factory=list)
    cmd_v: list[float] = dataclasses.field(default_factory=list)
    cmd_w: list[float] = dataclasses.field(default_factory=list)
    singular: int = 0
    # mid-level samples (P1) and episodes (P2)
    mid_t: list[float] = dataclasses.field(default_factory=list)
    mid_state: list[np.ndarray] = dataclasses.field(default_factory=list)
    mid_piece: list[int] = dataclasses.field(default_factory=list)
    mid_heading: list[float] = dataclasses.field(default_factory=list)  # the estimate's heading at each sample [rad]
    episodes: list[EpisodeBuilder] = dataclasses.field(default_factory=list)
    commands: list[Command] = dataclasses.field(default_factory=list)
    starts: list[Any] = dataclasses.field(default_factory=list)  # A1.start samples, one per move started
    # MPC
    solve_t: list[float] = dataclasses.field(default_factory=list)
    solve_s: list[float] = dataclasses.field(default_factory=list)
    solve_ok: list[bool] = dataclasses.field(default_factory=list)
    # realised cells (truth) and their change times
    cells: list[tuple[float, str | None]] = dataclasses.field(default_factory=list)
    pose_invalid: int = 0
    pose_samples: int = 0

    def arrays(self) -> dict[str, np.ndarray]:
        """The signals as arrays. Parallel lists are cut to their common length: a Ctrl-C can land between
        two appends of one sample (the interrupted sample is dropped, never misaligned)."""
        n_p = min(len(self.plant_t), len(self.plant_xy), len(self.est_xy))
        n_t = min(len(self.trk_t), len(self.ref_p), len(self.ref_dp), len(self.trk_plant), len(self.cmd_v),
                  len(self.cmd_w))
        n_m = min(len(self.mid_t), len(self.mid_state), len(self.mid_piece))

        def xy(v: list[Any]) -> np.ndarray:
            return np.asarray(v, dtype=float).reshape(-1, 2)

        return self._arrays(n_p, n_t, n_m, xy)

    def _arrays(self, n_p: int, n_t: int, n_m: int, xy: Any) -> dict[str, np.ndarray]:
        return {
            "plant_t": np.asarray(self.plant_t[:n_p], dtype=float),
            "plant_xy": xy(self.plant_xy[:n_p]),
            "est_xy": xy(self.est_xy[:n_p]),
            "trk_t": np.asarray(self.trk_t[:n_t], dtype=float),
            "ref_p": xy(self.ref_p[:n_t]),
            "ref_dp": xy(self.ref_dp[:n_t]),
            "trk_plant": xy(self.trk_plant[:n_t]),
            "cmd_v": np.asarray(self.cmd_v[:n_t], dtype=float),
            "cmd_w": np.asarray(self.cmd_w[:n_t], dtype=float),
            "mid_t": np.asarray(self.mid_t[:n_m], dtype=float),
            "mid_state": np.asarray(self.mid_state[:n_m], dtype=float).reshape(-1, 4),
            "mid_piece": np.asarray(self.mid_piece[:n_m], dtype=int),
            "mid_heading": np.asarray(self.mid_heading[:n_m], dtype=float),
            "solve_s": np.asarray(self.solve_s, dtype=float),
        }


@dataclasses.dataclass
class RunRecord:
    """Signals of a whole run: per robot, plus team-level events."""

    robots: dict[str, RobotRecord]
    team_cells: list[tuple[float, tuple[str | None, ...]]] = dataclasses.field(default_factory=list)
    plans: list[dict[str, Any]] = dataclasses.field(default_factory=list)
    steps: list[tuple[float, int, str]] = dataclasses.field(default_factory=list)
    lap_times: list[float] = dataclasses.field(default_factory=list)
    replans: list[tuple[float, str]] = dataclasses.field(default_factory=list)
    holds: int = 0
    deadlocks_released: int = 0
    settle_holds: int = 0  # robot-periods held for the start assumption A1.start
    order_holds: int = 0  # robot-periods held so that the interleaved word keeps the automaton's run alive
    stray_brakes: int = 0  # strays that braked a robot until the replan (run.brake_on_stray)
    rest_holds: int = 0  # hold periods in which a slow x_m was braked to rest
    #: robot → fraction of middle-layer periods it was not executing a move
    idle_fraction: dict[str, float] = dataclasses.field(default_factory=dict)
    #: run.team_execution, per plan its coupling (barriers, or why lock-step), the precedence holds
    team_execution: dict[str, Any] = dataclasses.field(default_factory=dict)

    @classmethod
    def for_robots(cls, names: list[str] | tuple[str, ...]) -> RunRecord:
        return cls({n: RobotRecord(n) for n in names})
