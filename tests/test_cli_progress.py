"""Progress bars: drawn with an ETA on a terminal, nothing at all otherwise."""

from __future__ import annotations

import io
import time
from pathlib import Path

import pytest

from hiercon_mj.cli import main
from hiercon_mj.commands.progress import RunProgress, Ticker, bars_enabled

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
