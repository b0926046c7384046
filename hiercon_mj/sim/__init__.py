"""MuJoCo side of the testbed: arenas from workspaces, the Elisa-3's sim-to-real knobs, the radio byte.

Public API: :func:`build_arena`, :class:`RobotKnobs`, :func:`preset`, :func:`load_preset`,
:func:`save_preset`, :func:`resolve_preset`, :class:`SimConfig`, :func:`quantize_speed`. The driver is
:class:`hiercon_mj.drivers.mujoco.MujocoDriver`.
"""

from hiercon_mj.sim.arena import DEFAULT_MODEL_PATH, build_arena, default_poses, label_colours
from hiercon_mj.sim.config import SimConfig
from hiercon_mj.sim.knobs import PRESETS, RobotKnobs, load_preset, preset, resolve_preset, save_preset
from hiercon_mj.sim.radio import quantize_speed

__all__ = [
    "DEFAULT_MODEL_PATH",
    "PRESETS",
    "RobotKnobs",
    "SimConfig",
    "build_arena",
    "default_poses",
    "label_colours",
    "load_preset",
    "preset",
    "quantize_speed",
    "resolve_preset",
    "save_preset",
]
