"""MuJoCo side of the testbed: arenas from workspaces, the Elisa-3's sim-to-real knobs, the radio byte.

Public API: :func:`build_arena`, :class:`RobotKnobs`, :func:`preset`, :func:`load_preset`,
:func:`save_preset`, :func:`resolve_preset`, :class:`SimConfig`, :func:`quantize_speed`. The driver is
:class:`hiercon_mj.drivers.mujoco.MujocoDriver`.

The arena functions load dm_control and MuJoCo on first use (``hiercon_mj.sim.arena``), so importing the
config section (``hiercon_mj.sim.config``, as every experiment file does) stays light.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from hiercon_mj.sim.config import SimConfig
from hiercon_mj.sim.knobs import (
    PRESETS,
    RobotKnobs,
    knobs_from_mapping,
    load_preset,
    preset,
    resolve_preset,
    save_preset,
)
from hiercon_mj.sim.radio import quantize_speed

if TYPE_CHECKING:
    from hiercon_mj.sim.arena import DEFAULT_MODEL_PATH, build_arena, check_robot_names, default_poses, label_colours

_ARENA = ("DEFAULT_MODEL_PATH", "build_arena", "check_robot_names", "default_poses", "label_colours")


def __getattr__(name: str) -> Any:
    if name in _ARENA:
        from hiercon_mj.sim import arena

        return getattr(arena, name)
    raise AttributeError(f"module 'hiercon_mj.sim' has no attribute {name!r}")

__all__ = [
    "DEFAULT_MODEL_PATH",
    "PRESETS",
    "RobotKnobs",
    "SimConfig",
    "build_arena",
    "check_robot_names",
    "default_poses",
    "knobs_from_mapping",
    "label_colours",
    "load_preset",
    "preset",
    "quantize_speed",
    "resolve_preset",
    "save_preset",
]
