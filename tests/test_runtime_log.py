"""The run log: MCAP round trip, NaN handling, truncated files, run directories, the TOML writer."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from hiercon_mj.errors import ConfigError
from hiercon_mj.experiment import experiment_from_dict, load_experiment
from hiercon_mj.runtime.log import RunDirectory, RunLogWriter, default_run_dir, read_run, robot_topic, toml_dumps

ROOT = Path(__file__).resolve().parents[1]


def test_round_trip_arrays_and_standard_reader(tmp_path: Path) -> None:
    with RunLogWriter(tmp_path / "log.mcap") as log:
        log.write("/run/info", 0.0, {"experiment": "x", "robots": ["a", "b"]})
        for k in range(200):
            t = 0.01 * k
            log.write_robot("a", "pose_true", t, {"x": np.float64(t), "y": float("nan") if k == 3 else 1.0,
                                                  "theta": 0.5})
        log.write_robot("b", "mpc", 0.0, {"success": True, "states": np.ones((16, 4)), "transition": ("c1", "c2"),
                                           "n": 0, "reason": ""})
    run = read_run(tmp_path)
    assert not run.truncated and run.robots == ["a", "b"] and run.info["experiment"] == "x"
    pose = run.robot("a", "pose_true")
    assert len(pose) == 200
    np.testing.assert_allclose(pose.t, 0.01 * np.arange(200))
    assert np.isnan(pose["y"][3]) and pose["y"][4] == 1.0
    assert run.robot("b", "mpc")["states"].shape == (1, 16, 4)
    assert run.robot("a", "wheels").messages == []  # never written: empty, not an error
    with pytest.raises(KeyError, match="no field"):
        pose["nope"]
    # any MCAP reader opens it: JSON messages with JSON schemas
    with open(tmp_path / "log.mcap", "rb") as f:
        reader = make_reader(f)
        seen = {ch.topic: (ch.message_encoding, sch.encoding) for sch, ch, _ in reader.iter_messages()}
    with open(tmp_path / "log.mcap", "rb") as f:
        msgs = [json.loads(m.data) for _, _, m in make_reader(f).iter_messages(topics=[robot_topic("a", "pose_true")])]
    assert seen[robot_topic("a", "pose_true")] == ("json", "jsonschema")
    assert msgs[3]["y"] is None  # NaN is written as JSON null


def test_unknown_topic_and_closed_writer(tmp_path: Path) -> None:
    log = RunLogWriter(tmp_path / "log.mcap")
    with pytest.raises(ValueError, match="unknown log topic"):
        log.write("/nope", 0.0, {})
    with pytest.raises(ValueError, match="unknown robot topic kind"):
        log.write_robot("a", "nope", 0.0, {})
    log.close()
    log.close()  # idempotent
    with pytest.raises(ValueError, match="closed"):
        log.write("/status", 0.0, {"event": "x"})


def test_truncated_log_keeps_every_flushed_chunk(tmp_path: Path) -> None:
    path = tmp_path / "log.mcap"
    log = RunLogWriter(path, chunk_size=2048)
    for k in range(3000):
        log.write_robot("a", "wheels", 0.01 * k, {"left": 0.1, "right": 0.2})
    log.flush()  # the process "dies" right after this periodic flush: no summary section, no footer
    data = path.read_bytes()
    cut = tmp_path / "cut" / "log.mcap"
    cut.parent.mkdir()
    cut.write_bytes(data[: len(data) - 100])  # and the last record is cut in the middle
    run = read_run(cut.parent)
    assert run.truncated and run.summary is None
    n = len(run.robot("a", "wheels"))
    assert 2500 < n <= 3000  # every message up to the flush but the chunk the cut went into
    np.testing.assert_allclose(run.robot("a", "wheels").t, 0.01 * np.arange(n))
    log.close()
    assert not read_run(path).truncated and len(read_run(path).robot("a", "wheels")) == 3000


def test_run_directory_and_default_names(tmp_path: Path) -> None:
    rd = RunDirectory(tmp_path / "r").create()
    assert rd.figures.is_dir()
    rd.log.write_bytes(b"x")
    with pytest.raises(ConfigError, match="already holds a log"):
        RunDirectory(tmp_path / "r").create()
    a = default_run_dir(tmp_path, "exp", seed=3, stamp="20260101-000000")
    assert a.name == "exp-20260101-000000-s3"
    a.mkdir()
    assert default_run_dir(tmp_path, "exp", seed=3, stamp="20260101-000000").name == "exp-20260101-000000-s3-2"


@pytest.mark.parametrize("name", ["thesis_ch7", "lab_case1", "team3"])
def test_toml_writer_round_trips_experiments(name: str) -> None:
    exp = load_experiment(ROOT / "experiments" / f"{name}.toml")
    text = toml_dumps(exp.to_dict())
    assert experiment_from_dict(tomllib.loads(text)) == exp


@pytest.mark.slow
def test_every_message_of_a_real_run_validates_against_its_schema(tmp_path: Path) -> None:
    """The JSON schemas in the file describe what the runtime actually writes (checked with jsonschema)."""
    import jsonschema
    from mcap.reader import make_reader

    from hiercon_mj.runtime.runner import run_experiment, with_run_options

    exp = with_run_options(load_experiment(ROOT / "experiments" / "thesis_ch7.toml"), driver="ideal", duration=8.0)
    run_experiment(exp, out_dir=tmp_path / "run", figures=False, status=lambda line: None)
    seen: set[str] = set()
    with open(tmp_path / "run" / "log.mcap", "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
            jsonschema.validate(json.loads(message.data), json.loads(schema.data))
            seen.add(channel.topic.rsplit("/", 1)[-1] if channel.topic.startswith("/robot/") else channel.topic)
    assert {"/run/info", "/plan", "/plan/step", "/contracts", "/status", "pose_true", "pose_observed", "estimate",
            "wheels", "unicycle", "reference", "mpc", "cell"} <= seen


def test_write_robots_writes_the_messages_write_robot_writes(tmp_path: Path) -> None:
    msgs = [("a", "pose_true", {"x": np.float64(0.1), "y": 0.2, "theta": float("nan")}),
            ("b", "wheels", {"left": 0.1, "right": -0.2}), ("a", "wheels", {"left": 0.0, "right": 0.0})]
    for name, batch in (("one", False), ("many", True)):
        (tmp_path / name).mkdir()
        with RunLogWriter(tmp_path / name / "log.mcap") as log:
            for k in range(3):
                if batch:
                    log.write_robots(0.01 * k, msgs)
                else:
                    for robot, kind, message in msgs:
                        log.write_robot(robot, kind, 0.01 * k, message)
            assert log.message_count == 9
    seen = {}
    for name in ("one", "many"):
        with open(tmp_path / name / "log.mcap", "rb") as f:
            seen[name] = [(ch.topic, m.log_time, m.sequence, m.data) for _, ch, m in make_reader(f).iter_messages()]
    assert seen["one"] == seen["many"] and len(seen["one"]) == 9
    log = RunLogWriter(tmp_path / "x.mcap")
    with pytest.raises(ValueError, match="unknown robot topic kind"):
        log.write_robots(0.0, [("a", "nope", {})])
    log.close()
    with pytest.raises(ValueError, match="closed"):
        log.write_robots(0.0, msgs)
