"""Progress bars: drawn with an ETA on a terminal, nothing at all otherwise."""

from __future__ import annotations

import io
import time
from pathlib import Path

import pytest

from hiercon_mj.cli import main
from hiercon_mj.commands.progress import WORK_FORMAT, RunProgress, Ticker, bars_enabled

CH7 = str(Path(__file__).resolve().parents[1] / "experiments" / "thesis_ch7.toml")


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_bars_only_on_a_terminal(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("HIERCON_PROGRESS", raising=False)
    assert bars_enabled(stream=Terminal()) and not bars_enabled(stream=io.StringIO())
    assert not bars_enabled(stream=Terminal(), quiet=True)
    monkeypatch.setenv("HIERCON_PROGRESS", "0")
    assert not bars_enabled(stream=Terminal())
    monkeypatch.setenv("HIERCON_PROGRESS", "1")
    assert bars_enabled(stream=io.StringIO())


def test_run_progress_shows_percent_and_eta() -> None:
    term = Terminal()
    bar = RunProgress("ch7", enabled=True, stream=term)
    bar(1.0, None)
    time.sleep(0.05)
    bar(5.0, 20.0)
    bar.close()
    text = term.getvalue()
    assert "ch7: t = 1.0 s" in text and "25%" in text and "t = 5.0/20.0 s" in text
    assert "<" in text.split("25%")[1]  # tqdm's [elapsed<remaining]
    quiet = io.StringIO()
    off = RunProgress("ch7", enabled=False, stream=quiet)
    off(5.0, 20.0)
    off.close()
    assert quiet.getvalue() == "" and off.calls == 1


def test_ticker_keeps_the_clock_moving() -> None:
    term = Terminal()
    with Ticker("calibrate", total=2, enabled=True, interval=0.02, stream=term) as t:
        t.stage(0, "robot a")
        time.sleep(0.1)
        t.stage(1, "robot b")
    assert "robot a" in term.getvalue() and "1/2" in term.getvalue()


def test_work_bar_reports_its_total_and_an_eta() -> None:
    """The calibrate/compare bar: weighted work (floats), percent and tqdm's [elapsed<remaining]."""
    term = Terminal()
    with Ticker("compare", total=8.0, enabled=True, interval=10.0, stream=term, bar_format=WORK_FORMAT) as t:
        t.stage(1.0, "replay nominal")
        time.sleep(0.02)
        t.stage(2.0, "closed loop nominal")
        t.set_total(4.0)  # a corrected estimate
        assert (t.total, t.done) == (4.0, 2.0)
        t.stage(3.0, "closed loop nominal")
    text = term.getvalue()
    assert "compare:  12%|" in text and "compare:  75%|" in text and ", closed loop nominal]" in text
    last = text.rsplit("compare:", 1)[1]
    assert "<" in last and "<?" not in last  # an ETA once the work has moved
    quiet = io.StringIO()
    with Ticker("compare", total=8.0, enabled=False, stream=quiet, bar_format=WORK_FORMAT) as t:
        t.stage(4.0, "replay")
    assert quiet.getvalue() == "" and t.done == 4.0


class _StopError(Exception):
    pass


@pytest.mark.parametrize("command", ["sweep", "tune"])
@pytest.mark.slow
def test_sweep_and_tune_bars_only_on_a_terminal(command: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """`hiercon sweep`/`tune` hand their bar switch to the runner: off when stderr is no terminal."""
    import hiercon_mj.experiments.sweep as sweep
    import hiercon_mj.experiments.tune.study as study

    seen: list[bool] = []

    def fake(*_a: object, progress: bool, **_k: object) -> None:
        seen.append(progress)
        raise _StopError

    monkeypatch.setattr(sweep, "run_sweep", fake)
    monkeypatch.setattr(study, "run_tune", fake)
    file = str(Path(CH7).parent / "tune_thesis_gains.toml")
    monkeypatch.delenv("HIERCON_PROGRESS", raising=False)
    for env, extra, expect in ((None, [], False), ("1", [], True), ("1", ["--no-progress"], False)):
        if env is not None:
            monkeypatch.setenv("HIERCON_PROGRESS", env)
        with pytest.raises(_StopError):
            main([command, file, "--out", "unused", *extra])
        assert seen.pop() is expect, (env, extra)


@pytest.mark.slow
def test_hiercon_run_draws_a_bar_only_when_asked(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    # status (and so bar) updates every run.status_period wall seconds: a short period, so that the bar
    # moves however fast the machine runs the 30 simulated seconds
    fast = tmp_path / "ch7.toml"
    text = Path(CH7).read_text(encoding="utf-8")
    assert text.rstrip().splitlines()[-1].startswith("laps") and "\n[run]\n" in text  # [run] is the last table
    fast.write_text(text + "status_period = 0.02\n", encoding="utf-8")
    argv = ["run", str(fast), "--driver", "mujoco", "--duration", "30", "--no-figures"]
    monkeypatch.setenv("HIERCON_PROGRESS", "1")  # stands for a terminal
    assert main([*argv, "--out", str(tmp_path / "a")]) == 3
    err = capsys.readouterr().err
    assert "thesis_ch7:" in err and "/30.0 s [" in err and "<" in err
    monkeypatch.delenv("HIERCON_PROGRESS")  # pytest's stderr is not a terminal: status lines, no bar
    assert main([*argv, "--out", str(tmp_path / "b")]) == 3
    err = capsys.readouterr().err
    assert "%|" not in err and "/30.0 s [" not in err
