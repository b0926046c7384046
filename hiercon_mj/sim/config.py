"""Config section ``[sim]``: the sim-to-real knobs of the MuJoCo Elisa-3 (all seeded)."""

from __future__ import annotations

import dataclasses

from hiercon_mj.config import field


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """Simulation settings. Robot-level knobs come from a named preset, overridable per field."""

    timestep: float = field(0.001, doc="physics timestep [s]")
    observation_period: float = field(0.01, doc="pose-source (mocap) period [s]")
    command_period: float = field(0.01, doc="command (radio) period [s]")
    preset: str = field("nominal", doc="robot preset: 'nominal', 'worn', or a preset TOML file")
