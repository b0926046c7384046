"""Sim-to-real knobs of one simulated Elisa-3: :class:`RobotKnobs`, named presets, TOML presets.

Every way the simulated robot may differ from the ideal one lives in one frozen object, so a calibration
can write it, an experiment can name it, and a sweep can vary it. Randomness is not in here: the noise
*levels* are knobs, the noise *samples* come from the seed passed to ``Driver.reset``.

The chain a set-point goes through (see :mod:`hiercon_mj.drivers.mujoco`)::

    command [m/s] → radio byte (5 mm/s, ±127) → latency → firmware: |v| < deadband → 0,
    ω_set = v / r_nominal → motor: ω_true = wheel_gain · ω_set · (1 + motor noise), clipped to
    wheel_speed_max → the speed loop in MuJoCo (velocity actuator) → wheels of radius
    r_nominal · radius_scale roll on the floor

Odometry is the firmware's: it integrates the *measured* wheel speeds (ω_true / wheel_gain, i.e. what
back-EMF sensing reports, times r_nominal) over the firmware's wheel distance, so it sees neither the gain
nor the radius mismatch, and adds its own noise.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from hiercon_mj.config import field, from_mapping, read_toml, to_mapping, write_toml
from hiercon_mj.errors import ConfigError


def _pair(name: str, value: tuple[float, float], *, positive: bool = True) -> None:
    if len(value) != 2 or not all(isinstance(v, int | float) and math.isfinite(v) for v in value):
        raise ValueError(f"`{name}` must be two finite numbers (left, right), got {value!r}")
    if positive and not all(v > 0 for v in value):
        raise ValueError(f"`{name}` must be positive (left, right), got {value!r}")


def _nonneg(name: str, value: float) -> None:
    if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
        raise ValueError(f"`{name}` must be a finite number >= 0, got {value!r}")


@dataclasses.dataclass(frozen=True)
class RobotKnobs:
    """All sim-to-real knobs of one robot. The defaults are the nominal robot: no asymmetry, no noise.

    Pairs are ``(left, right)``. ``None`` means "what the MJCF model says".
    """

    wheel_gain: tuple[float, float] = field(
        (1.0, 1.0), unit="-",
        doc="true wheel speed / set-point per wheel [-] (back-EMF calibration error of each motor)"
    )
    radius_scale: tuple[float, float] = field((1.0, 1.0), unit="-",
                                              doc="true wheel radius / nominal radius per wheel [-]")
    wheel_speed_max: tuple[float, float] | None = field(
        None, unit="rad/s", doc="top wheel speed per wheel [rad/s]; None = the MJCF ctrlrange (133.33 = 0.6 m/s)"
    )
    deadband: float = field(0.0, unit="m/s", doc="set-points with |v| below this give no motion [m/s]")
    command_latency: float = field(0.0, unit="s", doc="radio + firmware delay from sending a command to its effect [s]")
    motor_noise: float = field(0.0, unit="-", doc="relative std of the wheel speed, redrawn every command period [-]")
    pose_noise: float = field(0.0, unit="m", doc="std of the pose source's position, per axis [m]")
    pose_heading_noise: float = field(0.0, unit="rad", doc="std of the pose source's heading [rad]")
    pose_dropout: float = field(0.0, unit="1", doc="probability that a pose sample is missing [-], in [0, 1)")
    pose_latency: float = field(0.0, unit="s",
                                doc="age of the pose sample when it arrives [s] (whole observation periods)")
    odometry_wheel_base: float | None = field(
        None, unit="m",
        doc="wheel distance the odometry uses [m]; None = the firmware's (MJCF `firmware_wheel_distance`)"
    )
    odometry_noise: float = field(0.0, unit="-", doc="relative std of each measured wheel increment, per sample [-]")
    speed_noise: float = field(0.0, unit="m/s", doc="std of the measured wheel speeds reported to the host [m/s]")

    def __post_init__(self) -> None:
        _pair("wheel_gain", self.wheel_gain)
        _pair("radius_scale", self.radius_scale)
        if self.wheel_speed_max is not None:
            _pair("wheel_speed_max", self.wheel_speed_max)
        for name in ("deadband", "command_latency", "motor_noise", "pose_noise", "pose_heading_noise",
                     "pose_latency", "odometry_noise", "speed_noise"):
            _nonneg(name, getattr(self, name))
        if not (isinstance(self.pose_dropout, int | float) and 0.0 <= self.pose_dropout < 1.0):
            raise ValueError(f"`pose_dropout` must be in [0, 1), got {self.pose_dropout!r}")
        if self.odometry_wheel_base is not None and not (
            isinstance(self.odometry_wheel_base, int | float) and self.odometry_wheel_base > 0
        ):
            raise ValueError(f"`odometry_wheel_base` must be a positive length [m], got {self.odometry_wheel_base!r}")
        if self.motor_noise >= 0.5:
            raise ValueError(f"`motor_noise` must be < 0.5 (relative std), got {self.motor_noise!r}")

    def replace(self, **changes: Any) -> RobotKnobs:
        """A copy with fields replaced (validated)."""
        return dataclasses.replace(self, **changes)


#: Named presets. "webots" is the nominal robot with Webots' built-in top-speed asymmetry; "worn" is a used
#: robot on a busy radio with a cheap pose source; "lab" is a typical well-kept lab robot.
PRESETS: dict[str, RobotKnobs] = {
    "nominal": RobotKnobs(),
    "webots": RobotKnobs(wheel_speed_max=(133.33, 140.0)),
    "lab": RobotKnobs(
        wheel_gain=(0.99, 1.0),
        wheel_speed_max=(133.33, 140.0),
        deadband=0.005,
        command_latency=0.02,
        motor_noise=0.01,
        pose_noise=0.0005,
        pose_heading_noise=0.005,
        pose_dropout=0.005,
        odometry_noise=0.01,
        speed_noise=0.002,
    ),
    "worn": RobotKnobs(
        wheel_gain=(0.95, 1.02),
        radius_scale=(0.98, 1.0),
        wheel_speed_max=(120.0, 140.0),
        deadband=0.015,
        command_latency=0.04,
        motor_noise=0.04,
        pose_noise=0.002,
        pose_heading_noise=0.02,
        pose_dropout=0.03,
        pose_latency=0.01,
        odometry_noise=0.03,
        speed_noise=0.01,
    ),
}


def preset(name: str) -> RobotKnobs:
    """The named preset ('nominal', 'webots', 'lab', 'worn'); ``ConfigError`` names the known ones."""
    try:
        return PRESETS[name]
    except KeyError:
        raise ConfigError(f"unknown robot preset {name!r}; known: {', '.join(PRESETS)}") from None


def knobs_from_mapping(data: Mapping[str, Any], *, source: str = "preset") -> RobotKnobs:
    """Knobs from a plain table: optional ``base`` (a preset name, default 'nominal') plus field overrides.

    Raises:
        ConfigError: unknown key or bad value, named with ``source``.
    """
    data = dict(data)
    base = data.pop("base", "nominal")
    if not isinstance(base, str):
        raise ConfigError(f"{source}: `base` must be a preset name, got {base!r}")
    merged = {**to_mapping(preset(base)), **data}
    try:
        return from_mapping(RobotKnobs, merged)
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from exc


def load_preset(path: str | Path) -> RobotKnobs:
    """Read a preset TOML file: top-level keys are :class:`RobotKnobs` fields, plus optional ``base``.

    Example (what a calibration writes)::

        base = "nominal"
        wheel_gain = [0.97, 1.0]
        command_latency = 0.03

    Raises:
        ConfigError: missing file, invalid TOML, unknown key or bad value (file and key named).
    """
    path = Path(path)
    data = read_toml(path, what="robot preset file")
    return knobs_from_mapping(data, source=str(path))


def save_preset(knobs: RobotKnobs, path: str | Path, *, comment: str = "") -> None:
    """Write ``knobs`` as a preset TOML file that :func:`load_preset` reads back to an equal object."""
    write_toml(path, to_mapping(knobs), comment=comment)


def resolve_preset(spec: str) -> RobotKnobs:
    """A preset by name, or by path when ``spec`` ends in ``.toml`` (what ``sim.preset`` may hold)."""
    if spec.endswith(".toml"):
        return load_preset(spec)
    return preset(spec)
