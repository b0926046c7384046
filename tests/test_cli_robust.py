"""The CLI on bad input, at a closed pipe, with existing run directories, and its lazy start-up."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from hiercon_mj.cli import COMMANDS, build_parser, main
from hiercon_mj.commands.exitcodes import EPILOG, MEANINGS, ExitCode, for_exception
from hiercon_mj.config import read_toml
from hiercon_mj.errors import ConfigError, DriverError, PlanningError, SpecError

ROOT = Path(__file__).resolve().parents[1]
CH7 = ROOT / "experiments" / "thesis_ch7.toml"
ENV = dict(os.environ, PYTHONPATH=str(ROOT))


# -- TOML files ----------------------------------------------------------------------------------------


def test_read_toml_accepts_a_utf8_bom(tmp_path: Path) -> None:
    f = tmp_path / "bom.toml"
    f.write_bytes(b"\xef\xbb\xbf" + CH7.read_bytes())
    assert read_toml(f, what="experiment file")["name"] == "thesis_ch7"


def test_read_toml_names_binary_and_non_utf8_files(tmp_path: Path) -> None:
    f = tmp_path / "x.toml"
    f.write_bytes(b"\x7fELF\x02\x01\x01\x00\x00\x00" * 50)
    with pytest.raises(ConfigError, match=r"experiment file '.*x\.toml' is a binary file"):
        read_toml(f, what="experiment file")
    f.write_bytes('name = "caf\xe9"\n'.encode("latin-1"))
    with pytest.raises(ConfigError, match=r"not UTF-8 text \(undecodable byte at offset 11\)"):
        read_toml(f, what="sweep file")
    with pytest.raises(ConfigError, match="is a directory"):
        read_toml(tmp_path, what="lab file")


def test_experiment_and_sweep_files_are_told_apart() -> None:
    with pytest.raises(ConfigError, match=r"is an experiment file .*hiercon run FILE.*; it is not a sweep file"):
        read_toml(CH7, what="sweep file")
    sweep = ROOT / "experiments" / "sweep_goto_gains.toml"
    with pytest.raises(ConfigError, match=r"is a sweep file .*hiercon sweep FILE.*; it is not an experiment file"):
        read_toml(sweep, what="experiment file")
    assert read_toml(CH7, what="lab file")["name"] == "thesis_ch7"  # lab check reads an experiment's [lab]


def test_bad_files_through_the_cli_are_one_line_and_exit_2(tmp_path: Path,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    binary = tmp_path / "b.toml"
    binary.write_bytes(bytes(range(256)) * 4)
    for argv in (["plan", str(binary)], ["sweep", str(binary)], ["lab", "check", str(binary)],
                 ["run", str(binary)], ["sweep", str(CH7)]):
        assert main(argv) == ExitCode.USAGE, argv
        err = capsys.readouterr().err
        assert err.startswith(f"hiercon {argv[0]}: error: ") and err.count("\n") == 1, err
        assert "Traceback" not in err


def test_laps_and_duration_are_checked(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for argv, key in ((["run", str(CH7), "--laps", "0"], "--laps"), (["demo", "--laps", "0"], "--laps"),
                      (["run", str(CH7), "--duration", "0"], "--duration"),
                      (["run", str(CH7), "--duration", "nan"], "--duration")):
        assert main(argv) == ExitCode.USAGE, argv
        err = capsys.readouterr().err
        assert key in err and "got" in err
    zero = tmp_path / "zero.toml"
    zero.write_text(CH7.read_text(encoding="utf-8").replace("\nlaps = 1\n", "\nlaps = 0\n", 1), encoding="utf-8")
    assert "laps = 0" in zero.read_text(encoding="utf-8")
    assert main(["run", str(zero), "--driver", "ideal"]) == ExitCode.USAGE
    assert "`run.laps` must be at least 1" in capsys.readouterr().err


# -- exit codes, help, lazy imports --------------------------------------------------------------------


def test_exit_codes_for_exceptions() -> None:
    assert for_exception(ConfigError("x")) == for_exception(SpecError("x")) == ExitCode.USAGE == 2
    assert for_exception(PlanningError("x")) == for_exception(DriverError("x")) == ExitCode.ERROR == 1
    assert for_exception(KeyboardInterrupt()) == ExitCode.INTERRUPTED == 130


def test_exit_codes_are_in_help_and_readme(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert EPILOG in out
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    section = readme[readme.index("## Exit codes"):]
    section = section[: section.index("\n## ", 4)]
    codes = {int(m) for m in re.findall(r"^\| `(\d+)` \|", section, flags=re.M)}
    assert codes == {int(c) for c in MEANINGS}
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    assert "130" in capsys.readouterr().out


def test_the_lazy_help_lines_equal_the_commands_own() -> None:
    full = build_parser()
    sub = next(a for a in full._actions if a.dest == "command")
    helps = {a.dest: a.help for a in sub._choices_actions}
    assert helps == COMMANDS


def test_help_imports_no_command_module() -> None:
    code = ("import sys\nfrom hiercon_mj.cli import main\n"
            "try:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
            "heavy = [m for m in sys.modules if m.split('.')[0] in ('numpy', 'scipy', 'control', 'mujoco', "
            "'casadi', 'matplotlib', 'spot') or m.startswith('hiercon_mj.commands.') and "
            "m != 'hiercon_mj.commands.exitcodes']\nprint('HEAVY', sorted(heavy))\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=ENV, timeout=60)
    assert "HEAVY []" in res.stdout, res.stdout + res.stderr


def test_a_closed_pipe_is_exit_141_without_a_traceback() -> None:
    r, w = os.pipe()
    os.close(r)  # the reader is gone before the first write: `hiercon plan FILE --json | head -0`
    try:
        res = subprocess.run([sys.executable, "-m", "hiercon_mj.cli", "plan", str(CH7), "--json"], stdout=w,
                             stderr=subprocess.PIPE, text=True, env=ENV, timeout=120)
    finally:
        os.close(w)
    assert res.returncode == ExitCode.BROKEN_PIPE, res.stderr
    assert "Traceback" not in res.stderr and "BrokenPipe" not in res.stderr


# -- run directories -----------------------------------------------------------------------------------


def _stub_run(path: Path) -> Path:
    """What an early Ctrl-C left before run directories were atomic: config, empty figures, a 35-byte log."""
    (path / "figures").mkdir(parents=True)
    (path / "config.toml").write_text('name = "x"\n', encoding="utf-8")
    (path / "log.mcap").write_bytes(b"\x89MCAP0\r\n" + b"\x01" * 27)
    return path


def test_existing_out_is_refused_with_a_clear_message(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    stub = _stub_run(tmp_path / "old")
    assert main(["run", str(CH7), "--driver", "ideal", "--out", str(stub), "--quiet"]) == ExitCode.USAGE
    err = capsys.readouterr().err
    assert "already holds an incomplete run" in err and "--force" in err
    beside = tmp_path / "beside"  # a run and the user's own file: --force never deletes it
    _stub_run(beside)
    (beside / "notes.txt").write_text("precious", encoding="utf-8")
    for argv in (["run", str(CH7), "--out", str(beside), "--force"], ["demo", "--out", str(beside)]):
        assert main(argv) == ExitCode.USAGE
        assert "holds a run and other files (notes.txt); it is never replaced" in capsys.readouterr().err
    assert (beside / "notes.txt").read_text(encoding="utf-8") == "precious"
    file_out = tmp_path / "f"
    file_out.write_text("", encoding="utf-8")
    assert main(["run", str(CH7), "--out", str(file_out)]) == ExitCode.USAGE
    assert "is a file" in capsys.readouterr().err


@pytest.mark.parametrize("command", ["view", "calibrate", "compare", "video"])
def test_readers_refuse_an_incomplete_run(tmp_path: Path, command: str, capsys: pytest.CaptureFixture[str]) -> None:
    stub = _stub_run(tmp_path / "stub")
    assert main([command, str(stub)]) == ExitCode.USAGE
    err = capsys.readouterr().err
    assert "incomplete run" in err and "never closed" in err, err
    partial = _stub_run(tmp_path / ".run.partial-123")
    assert main([command, str(partial)]) == ExitCode.USAGE
    assert "still being written" in capsys.readouterr().err
    assert main([command, str(tmp_path / "nothing")]) == ExitCode.USAGE
    err = capsys.readouterr().err
    # issue 28 item 4: the command's name once (the CLI's prefix), not "hiercon view: error: hiercon view: ..."
    assert err == f"hiercon {command}: error: no run directory {str(tmp_path / 'nothing')!r}: no such directory\n"
    (tmp_path / "x.toml").write_bytes(CH7.read_bytes())
    assert main([command, str(tmp_path / "x.toml")]) == ExitCode.USAGE
    err = capsys.readouterr().err
    assert err.count(f"hiercon {command}") == 3 and "x.toml/log.mcap" not in err, err
    assert "is a file, not a run directory" in err and "it looks like an experiment file: run it first" in err


@pytest.mark.slow
def test_demo_twice_and_run_force(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "runs" / "demo"
    assert main(["demo", "--driver", "ideal", "--out", str(out), "--quiet"]) == 0
    first = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    (out / "calibration" / "elisa1").mkdir(parents=True)  # what a later `hiercon calibrate` adds: still a run
    (out / "calibration" / "elisa1" / "preset.toml").write_text("x = 1\n", encoding="utf-8")
    assert main(["demo", "--driver", "ideal", "--out", str(out), "--quiet", "--seed", "3"]) == 0
    second = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert first["seed"] == 0 and second["seed"] == 3 and not (out / "calibration").exists()
    captured = capsys.readouterr()
    assert "replacing the previous run" in captured.err
    # the derived calibration is never deleted: the previous run is kept whole under its own name (issue 28)
    kept = [p for p in out.parent.iterdir() if p.name.startswith("demo-previous-")]
    assert len(kept) == 1 and (kept[0] / "calibration" / "elisa1" / "preset.toml").is_file()
    assert json.loads((kept[0] / "summary.json").read_text(encoding="utf-8"))["seed"] == 0
    assert f"(the previous run, with its calibration, is kept whole as {kept[0]})" in captured.out
    assert main(["run", str(CH7), "--driver", "ideal", "--duration", "2", "--out", str(out), "--quiet"]) == 2
    assert main(["run", str(CH7), "--driver", "ideal", "--duration", "2", "--out", str(out), "--quiet",
                 "--force"]) == ExitCode.SPEC_NOT_SATISFIED
    assert json.loads((out / "summary.json").read_text(encoding="utf-8"))["verdict"] == "duration"
    assert sorted(p.name for p in out.parent.iterdir()) == ["demo", kept[0].name], "no temporary directories left"


def test_html_into_a_missing_folder(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from hiercon_mj.viz.synthetic import write_synthetic_run

    run_dir = write_synthetic_run(tmp_path / "run", duration=0.5)
    out = tmp_path / "new" / "folder" / "replay.html"
    assert main(["view", str(run_dir), "--html", str(out), "--fps", "2"]) == 0
    assert out.stat().st_size > 10_000
    capsys.readouterr()
    blocker = tmp_path / "file"
    blocker.write_text("", encoding="utf-8")
    assert main(["view", str(run_dir), "--html", str(blocker / "x.html")]) == ExitCode.USAGE
    err = capsys.readouterr().err
    assert "--html" in err and "cannot create its folder" in err and "Traceback" not in err
