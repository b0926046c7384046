"""The one TOML writer (:func:`hiercon_mj.config.toml_dumps` / :func:`write_toml`): round trips through tomllib."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import pytest

from hiercon_mj.config import ConfigError, read_toml, toml_dumps, write_toml
from hiercon_mj.experiment import experiment_from_dict, load_experiment
from hiercon_mj.sim import load_preset, preset, save_preset

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"


@pytest.mark.parametrize("name", ["thesis_ch7", "team3", "lab_case1", "lab_case2"])
def test_every_shipped_experiment_round_trips(name: str) -> None:
    exp = load_experiment(EXPERIMENTS / f"{name}.toml")
    text = toml_dumps(exp.to_dict())
    assert experiment_from_dict(tomllib.loads(text)) == exp
    assert toml_dumps(exp) == text  # a dataclass is written as its plain form


def test_values_and_keys() -> None:
    data = {
        "s": 'quote " and \\ and ünïcode\nnewline', "b": True, "i": -3, "f": 0.1, "big": 1e300,
        "nan": float("nan"), "inf": float("-inf"), "none": None, "arr": [1, 2, 3], "tup": (0.5, 1.5),
        "odd key": 1, "t": {"x": 1, "skip": None, "deep": {"y": [1.0]}}, "aot": [{"a": 1}, {"a": 2, "n": None}],
    }
    back = tomllib.loads(toml_dumps(data))
    assert back["s"] == data["s"] and back["b"] is True and back["i"] == -3 and back["f"] == 0.1
    assert back["big"] == 1e300 and math.isnan(back["nan"]) and back["inf"] == -math.inf
    assert "none" not in back and "skip" not in back["t"] and back["t"]["deep"]["y"] == [1.0]
    assert back["arr"] == [1, 2, 3] and back["tup"] == [0.5, 1.5] and back["odd key"] == 1
    assert back["aot"] == [{"a": 1}, {"a": 2}]


def test_comment_and_file(tmp_path: Path) -> None:
    path = write_toml(tmp_path / "x.toml", {"a": 1}, comment="first\n\nthird")
    text = path.read_text(encoding="utf-8")
    assert text.startswith("# first\n#\n# third\n")
    assert read_toml(path, what="test file") == {"a": 1}


def test_preset_round_trip(tmp_path: Path) -> None:
    knobs = preset("worn")
    save_preset(knobs, tmp_path / "p.toml", comment="worn robot")
    assert load_preset(tmp_path / "p.toml") == knobs
    assert (tmp_path / "p.toml").read_text(encoding="utf-8").startswith("# worn robot\n")


@pytest.mark.parametrize(("data", "key"), [({"a": {"b": object()}}, "a.b"), ({"l": [1, None]}, "l")])
def test_unwritable_values_are_named(data: dict, key: str) -> None:
    with pytest.raises(ConfigError, match=f"`{key}`"):
        toml_dumps(data)
