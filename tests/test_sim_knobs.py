"""RobotKnobs: validation, presets, TOML presets that round-trip."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from hiercon_mj.errors import ConfigError
from hiercon_mj.sim import PRESETS, RobotKnobs, load_preset, preset, resolve_preset, save_preset


def test_nominal_is_ideal() -> None:
    k = preset("nominal")
    assert k == RobotKnobs()
    assert k.wheel_gain == (1.0, 1.0) and k.radius_scale == (1.0, 1.0)
    assert k.command_latency == k.motor_noise == k.pose_noise == k.pose_dropout == k.odometry_noise == 0.0


def test_presets_exist_and_worn_is_asymmetric() -> None:
    assert {"nominal", "webots", "lab", "worn"} <= set(PRESETS)
    worn = preset("worn")
    assert worn.wheel_gain[0] != worn.wheel_gain[1]
    assert worn.command_latency > 0 and worn.pose_dropout > 0
    assert preset("webots").wheel_speed_max == (133.33, 140.0)
    with pytest.raises(ConfigError, match=r"unknown robot preset 'shiny'.*nominal"):
        preset("shiny")


def test_deadband_is_per_wheel_and_a_scalar_means_both(tmp_path: Path) -> None:
    assert RobotKnobs(deadband=0.015).deadband == (0.015, 0.015)
    assert RobotKnobs(deadband=(0.005, 0.02)).deadband == (0.005, 0.02)
    (tmp_path / "a.toml").write_text("deadband = 0.01\n")
    (tmp_path / "b.toml").write_text("deadband = [0.005, 0.02]\n")
    assert load_preset(tmp_path / "a.toml").deadband == (0.01, 0.01)
    assert load_preset(tmp_path / "b.toml").deadband == (0.005, 0.02)
    with pytest.raises(ValueError, match=r"deadband \(right\)"):
        RobotKnobs(deadband=(0.005, -0.02))
    save_preset(RobotKnobs(deadband=(0.005, 0.02)), tmp_path / "c.toml")
    assert load_preset(tmp_path / "c.toml") == RobotKnobs(deadband=(0.005, 0.02))


def test_frozen() -> None:
    with pytest.raises(dataclasses.FrozenInstanceError):
        RobotKnobs().deadband = 1.0  # type: ignore[misc]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"wheel_gain": (1.0, 0.0)}, "wheel_gain"),
        ({"radius_scale": (1.0,)}, "radius_scale"),
        ({"deadband": -0.1}, "deadband"),
        ({"pose_dropout": 1.0}, "pose_dropout"),
        ({"odometry_wheel_base": 0.0}, "odometry_wheel_base"),
        ({"wheel_speed_max": (100.0, float("inf"))}, "wheel_speed_max"),
    ],
)
def test_bad_values_name_the_field(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        RobotKnobs(**kwargs)


def test_toml_round_trip(tmp_path: Path) -> None:
    k = preset("worn").replace(wheel_gain=(0.97, 1.01), odometry_wheel_base=0.041)
    path = tmp_path / "robot7.toml"
    save_preset(k, path, comment="calibrated robot 7")
    assert load_preset(path) == k
    assert resolve_preset(str(path)) == k


def test_toml_base_and_errors(tmp_path: Path) -> None:
    p = tmp_path / "p.toml"
    p.write_text('base = "worn"\ncommand_latency = 0.05\n')
    assert load_preset(p) == preset("worn").replace(command_latency=0.05)
    p.write_text("wheel_gian = [1.0, 1.0]\n")
    with pytest.raises(ConfigError, match="wheel_gian"):
        load_preset(p)
    p.write_text("deadband = 'x'\n")
    with pytest.raises(ConfigError, match="deadband"):
        load_preset(p)
    p.write_text("deadband = \n")
    with pytest.raises(ConfigError, match="invalid TOML"):
        load_preset(p)
    with pytest.raises(ConfigError, match="cannot read"):
        load_preset(tmp_path / "missing.toml")


def test_a_relative_preset_file_is_read_from_the_experiment_files_folder(tmp_path: Path,
                                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    """Issue 24 item 5: ``sim.preset = "presets/worn_copy.toml"`` (and ``robots[].preset``) in
    ``lab/exp.toml`` means ``lab/presets/worn_copy.toml``, whatever the working directory. The fault: the
    run starts in another folder, where the relative path names no file (checked first); the MuJoCo
    driver must still get the file's knobs (the worn preset's, not the nominal default)."""
    from hiercon_mj.experiment import load_experiment
    from hiercon_mj.planning.workspace import workspace_from_config
    from hiercon_mj.runtime.setup import make_driver

    root = Path(__file__).resolve().parents[1]
    lab = tmp_path / "lab"
    (lab / "presets").mkdir(parents=True)
    save_preset(preset("worn"), lab / "presets" / "worn_copy.toml")
    text = (root / "experiments" / "thesis_ch7.toml").read_text()
    assert "[sim]" not in text
    (lab / "exp.toml").write_text(text + '\n[sim]\npreset = "presets/worn_copy.toml"\n')
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    assert not Path("presets/worn_copy.toml").exists()  # relative to the working directory: no such file
    exp = load_experiment(Path("..") / "lab" / "exp.toml")
    assert Path(exp.sim.preset).resolve() == (lab / "presets" / "worn_copy.toml").resolve()
    driver = make_driver(exp, workspace_from_config(exp.workspace), "mujoco")
    try:
        assert driver.knobs["elisa1"] == preset("worn") != preset("nominal")  # type: ignore[attr-defined]
    finally:
        driver.close()
    # robots[].preset the same way; a preset *name* and an absolute path are left alone
    data = text.replace("[[robots]]\n", '[[robots]]\npreset = "presets/worn_copy.toml"\n', 1)
    (lab / "exp2.toml").write_text(data)
    exp2 = load_experiment(lab / "exp2.toml")
    assert Path(str(exp2.robots[0].preset)).resolve() == (lab / "presets" / "worn_copy.toml").resolve()
    assert exp2.sim.preset == "nominal"
    absolute = str((lab / "presets" / "worn_copy.toml").resolve())
    (lab / "exp3.toml").write_text(text + f'\n[sim]\npreset = "{absolute}"\n')
    assert load_experiment(lab / "exp3.toml").sim.preset == absolute
