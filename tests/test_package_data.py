"""The MJCF model and the scenarios are package data, found with importlib.resources (one copy: the
top-level ``models/`` and ``experiments/``, reached through ``hiercon_mj/_data``)."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from hiercon_mj import resources
from hiercon_mj.errors import ConfigError

REPO = Path(__file__).resolve().parents[1]
TOP_MODELS = sorted(p.name for p in (REPO / "models").glob("*.xml"))
TOP_SCENARIOS = sorted(p.name for p in (REPO / "experiments").glob("*.toml"))


def test_resources_are_the_top_level_files() -> None:
    assert resources.model_path().samefile(REPO / "models" / "elisa3.xml")
    assert [f"{n}.toml" for n in resources.scenario_names()] == TOP_SCENARIOS
    for name in TOP_SCENARIOS:
        assert resources.scenario_path(name).samefile(REPO / "experiments" / name)
    assert "thesis_ch7" in resources.scenario_names()


def test_unknown_names_are_errors_listing_what_is_shipped() -> None:
    with pytest.raises(ConfigError, match=r"no shipped scenario 'nope' \(shipped: .*thesis_ch7"):
        resources.scenario_path("nope")
    with pytest.raises(ConfigError, match=r"no shipped model 'x.xml' \(shipped: elisa3.xml"):
        resources.model_path("x.xml")


def test_the_simulator_loads_the_packaged_model() -> None:
    from hiercon_mj.sim.arena import DEFAULT_MODEL_PATH

    assert resources.model_path() == DEFAULT_MODEL_PATH


@pytest.mark.slow
def test_the_wheel_holds_the_model_and_the_scenarios(tmp_path: Path) -> None:
    """Build the wheel; it must hold real copies (same bytes) of every model and scenario, and
    importlib.resources must find them in the unpacked wheel from another folder."""
    out = tmp_path / "dist"
    r = subprocess.run([sys.executable, "-m", "build", "--wheel", "--outdir", str(out), str(REPO)],
                       capture_output=True, text=True, check=False)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    (wheel,) = out.glob("hiercon_mj-*.whl")
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        for folder, files in (("models", TOP_MODELS), ("experiments", TOP_SCENARIOS)):
            for f in files:
                member = f"hiercon_mj/_data/{folder}/{f}"
                assert member in names, f"{member} missing from {wheel.name}"
                assert z.read(member) == (REPO / folder / f).read_bytes()
        site = tmp_path / "site"
        z.extractall(site)
    code = ("from hiercon_mj import resources; import sys; "
            "assert str(resources.model_path()).startswith(sys.argv[1]), resources.model_path(); "
            "print(resources.scenario_path('thesis_ch7').read_text().splitlines()[0])")
    r = subprocess.run([sys.executable, "-c", code, str(site)], capture_output=True, text=True, cwd=tmp_path,
                       env={"PYTHONPATH": str(site), "PATH": "/usr/bin:/bin"}, check=False)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.startswith("name = ")
