"""``hiercon lab check`` / ``hiercon lab run`` and the [lab] config table."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from hiercon_mj.cli import main
from hiercon_mj.commands.lab import load_lab_config, udev_rule_path
from hiercon_mj.drivers.radio import UDEV_RULE
from hiercon_mj.errors import ConfigError

EXPERIMENTS = Path(__file__).resolve().parent.parent / "experiments"


def test_check_against_the_emulators(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["lab", "check", "--emulate", "--wait", "0.3"]) == 0
    out = capsys.readouterr().out
    assert "[ok] robot elisa1 (address 3001):" in out and "battery 78% (ADC 900)" in out
    assert "NatNet 4.1" in out
    assert "[ok] mocap sees robot elisa1 (rigid body 1): at (" in out


def test_check_fails_a_weak_link(capsys: pytest.CaptureFixture[str]) -> None:
    # half the packets lost (independently): the ack ratio is far below the 80 % minimum
    assert main(["lab", "check", "--emulate", "--wait", "0.5", "--emulate-loss", "0.5"]) == 1
    out = capsys.readouterr().out
    assert "[FAIL] robot elisa1" in out and "link quality below the 80% minimum" in out
    assert "failed" in out and "longest gap" in out


def test_check_without_pyusb_says_how_to_install_it(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    for name in ("usb", "usb.core", "usb.util"):  # as on a machine without the lab extra
        monkeypatch.setitem(sys.modules, name, None)
    f = tmp_path / "lab.toml"
    f.write_text('[lab]\nrobots = [{ name = "elisa1", address = 3656, rigid_body = 1 }]\n', encoding="utf-8")
    assert main(["lab", "check", str(f)]) == 1
    out = capsys.readouterr().out
    assert "[FAIL] base station: the lab driver needs pyusb: pip install 'hiercon_mj[lab]'" in out


def test_check_without_a_dongle_says_how_to_fix(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("usb.core", reason="pyusb is not installed (the lab extra); see the test above")
    f = tmp_path / "lab.toml"
    f.write_text('[lab]\nrobots = [{ name = "elisa1", address = 3656, rigid_body = 1 }]\n', encoding="utf-8")
    assert main(["lab", "check", str(f)]) == 1
    out = capsys.readouterr().out
    assert "[FAIL] base station" in out and "udev" in out and "1915:0101" in out


def test_udev_rule_is_package_data() -> None:
    text = Path(udev_rule_path()).read_text(encoding="utf-8")
    assert UDEV_RULE in text


def test_lab_table_is_strict(tmp_path: Path) -> None:
    f = tmp_path / "lab.toml"
    f.write_text(
        '[[robots]]\nname = "a"\n[lab]\nrobots = [{ name = "a", address = 3656, rigid_body = 4 }]\n'
        '[lab.mocap]\nnatnet_version = "3.1"\ntransform = { up_axis = "z", yaw = 0.5 }\n'
        "[lab.safety]\nfatal_contracts = [\"P1\"]\n",
        encoding="utf-8",
    )
    cfg, names = load_lab_config(str(f))
    assert names == ["a"] and cfg.robot("a").rigid_body == 4
    assert cfg.mocap.transform.yaw == 0.5 and cfg.safety.fatal_contracts == ("P1",)
    f.write_text("[lab.safety]\nbogus = 1\n", encoding="utf-8")
    with pytest.raises(ConfigError, match=r"lab\.safety\.bogus"):
        load_lab_config(str(f))
    f.write_text('[lab]\nrobots = [{ name = "a", address = 0, rigid_body = 1 }]\n', encoding="utf-8")
    with pytest.raises(ConfigError, match="address"):
        load_lab_config(str(f))
    f.write_text(
        '[lab]\nrobots = [{ name = "a", address = 1, rigid_body = 1 }, { name = "b", address = 1, rigid_body = 2 }]\n',
        encoding="utf-8",
    )
    with pytest.raises(ConfigError, match="unique"):
        load_lab_config(str(f))


@pytest.mark.slow
def test_lab_case1_through_the_lab_driver(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The issue's end-to-end case: lab_case1 on LabDriver over both emulators satisfies its spec."""
    out_dir = tmp_path / "run"
    rc = main(["lab", "run", str(EXPERIMENTS / "lab_case1.toml"), "--emulate", "--out", str(out_dir),
               "--no-figures", "--quiet"])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "spec satisfied: yes" in out and "safety:" not in out
    summary = json.loads((out_dir / "summary.json").read_text(encoding="utf-8"))
    assert summary["spec_satisfied"] is True and (out_dir / "log.mcap").stat().st_size > 0


@pytest.mark.slow
def test_fault_during_a_run_ends_in_a_summary_that_says_why(tmp_path: Path) -> None:
    """Mocap goes silent 2 s into lab_case1: robots stopped, the run's summary names the cause."""
    from hiercon_mj.drivers.emulators import emulated_lab
    from hiercon_mj.drivers.lab import LabConfig
    from hiercon_mj.drivers.safety import SafetyStopError
    from hiercon_mj.experiment import load_experiment
    from hiercon_mj.runtime.runner import run_experiment, with_run_options
    from hiercon_mj.runtime.setup import build_components, make_driver

    exp = with_run_options(load_experiment(EXPERIMENTS / "lab_case1.toml"), driver="lab")
    comps = build_components(exp)
    lab = emulated_lab(make_driver(exp, comps.workspace, "mujoco"), workspace=comps.workspace,
                       config=LabConfig(), lockstep=True)
    out_dir = tmp_path / "run"
    with pytest.raises(SafetyStopError, match="mocap lost robot elisa1"):
        run_experiment(exp, out_dir=out_dir, components=comps, driver=lab.driver, figures=False,
                       events=[(2.0, lambda h: lab.natnet.pause())])
    summary = json.loads((out_dir / "summary.json").read_text(encoding="utf-8"))
    assert summary["verdict"] == "error" and "mocap lost robot elisa1" in summary["message"]
    assert lab.plant.last_command("elisa1").left == 0.0 and lab.plant.last_command("elisa1").right == 0.0


def test_the_shipped_lab_example_is_complete(capsys: pytest.CaptureFixture[str]) -> None:
    """experiments/lab_example.toml: an experiment whose [lab] section has every part the README names."""
    from hiercon_mj.experiment import load_experiment

    path = EXPERIMENTS / "lab_example.toml"
    exp = load_experiment(path)
    assert exp.run.driver == "lab" and exp.lab is not None
    assert [(r.name, r.address, r.rigid_body) for r in exp.lab.robots] == [("elisa1", 3656, 1)]
    assert [r.name for r in exp.robots] == [r.name for r in exp.lab.robots]
    assert exp.lab.mocap.server_address != "127.0.0.1" and exp.lab.mocap.transform.up_axis == "y"
    assert exp.lab.safety.mocap_timeout == 0.3
    cfg, names = load_lab_config(str(path))
    assert cfg == exp.lab and names == ["elisa1"]
    # Without the hardware, the check gets as far as looking for the dongle (not "no robots to check").
    assert main(["lab", "check", str(path)]) == 1
    out = capsys.readouterr().out
    assert out.startswith("[FAIL] base station") and "no robots" not in out
    assert main(["lab", "check", str(path), "--emulate", "--wait", "0.3"]) == 0
    out = capsys.readouterr().out
    assert "[ok] robot elisa1 (address 3656)" in out and "[ok] mocap sees robot elisa1 (rigid body 1)" in out


@pytest.mark.slow
def test_the_lab_example_runs_on_the_emulators(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out_dir = tmp_path / "run"
    rc = main(["lab", "run", str(EXPERIMENTS / "lab_example.toml"), "--emulate", "--out", str(out_dir),
               "--no-figures", "--quiet"])
    assert rc == 0, capsys.readouterr().out
    assert json.loads((out_dir / "summary.json").read_text(encoding="utf-8"))["spec_satisfied"] is True
