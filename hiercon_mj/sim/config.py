"""Config section ``[sim]``: the MuJoCo driver's rates and the robots' default preset."""

from __future__ import annotations

import dataclasses
import math

from hiercon_mj.config import field


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """Simulation settings. Robot-level knobs come from a named preset (see :mod:`hiercon_mj.sim.knobs`)."""

    timestep: float = field(0.001, unit="s", doc="physics timestep [s] (overrides the MJCF option)")
    observation_period: float = field(0.01, unit="s", doc="pose-source (mocap) period [s]; a multiple of timestep")
    command_period: float = field(0.01, unit="s", doc="command (radio) period [s]; a multiple of timestep")
    preset: str = field("nominal", doc="robot preset: 'nominal', 'webots', 'lab', 'worn', or a preset TOML file")
    model_path: str | None = field(None, doc="robot MJCF file; None = the packaged models/elisa3.xml")
    compensation: tuple[str, ...] = field(
        (), doc="compensation presets (wheel maps, one per robot, written by `hiercon calibrate`); () = off")
    wheel_loop: str = field("off", doc="PC-side wheel-speed loop: 'off', 'pi' or 'p' (the thesis's); needs presets")
    compensation_predict: bool = field(
        False, doc="latency-aware observations: poses moved forward by the commands in flight (needs presets)")

    def __post_init__(self) -> None:
        for name in ("timestep", "observation_period", "command_period"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"`{name}` must be a positive number of seconds, got {v!r}")
        if self.wheel_loop not in ("off", "pi", "p"):
            raise ValueError(f"`wheel_loop` must be 'off', 'pi' or 'p', got {self.wheel_loop!r}")
