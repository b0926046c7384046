"""Issue 29 item 6: the pinned constraints CI installs (``.ci/constraints.txt``) agree with pyproject.toml's
ranges and cover every dependency; ``.ci/run`` installs with them, ``.ci/run-latest`` without."""

from __future__ import annotations

import importlib.util
import os
import tomllib
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

ROOT = Path(__file__).resolve().parents[1]
CI = ROOT / ".ci"


@pytest.fixture(scope="module")
def tool():
    spec = importlib.util.spec_from_file_location("ci_constraints", CI / "constraints.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _requirements() -> list[Requirement]:
    # read here from pyproject.toml directly (not through the tool under test)
    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    reqs = list(project["dependencies"])
    for extra in ("test", "lab", "sweep"):
        reqs += project["optional-dependencies"][extra]
    return [Requirement(r) for r in reqs]


def test_every_dependency_is_pinned_inside_its_range(tool) -> None:
    pins = tool.read_pins(CI / "constraints.txt")
    assert len(pins) >= 50  # the closure, not only the direct dependencies
    for req in _requirements():
        name = canonicalize_name(req.name)
        assert name in pins, f"{req} is not pinned in .ci/constraints.txt"
        assert req.specifier.contains(Version(pins[name]), prereleases=True), (
            f"{name}=={pins[name]} is outside pyproject.toml's range {req}")
    assert "platformdirs" in pins and "hiercon-mj" not in pins


def test_pins_file_format_is_checked(tool, tmp_path: Path) -> None:
    bad = tmp_path / "c.txt"
    bad.write_text("# comment\nnumpy>=1.26\n", encoding="utf-8")
    with pytest.raises(SystemExit, match=r"c\.txt:2: not `name==version`"):
        tool.read_pins(bad)
    bad.write_text("numpy==2.0\nNumPy==2.1\n", encoding="utf-8")
    with pytest.raises(SystemExit, match="pinned twice"):
        tool.read_pins(bad)
    # a pin another platform needs is no difference; an unpinned or other version is
    assert tool.differences({"a": "1", "b": "2", "d": "4"}, {"a": "1", "b": "3", "c": "9"}) == [
        "b is 2, pinned 3", "d==4 is installed but not pinned"]


def test_ci_installs_with_the_pins_and_run_latest_without(tool) -> None:
    run = (CI / "run").read_text(encoding="utf-8")
    assert "-c .ci/constraints.txt -e '.[test,lab]'" in run and ".ci/constraints.py --check" in run
    latest = (CI / "run-latest").read_text(encoding="utf-8")
    assert "HIERCON_CI_LATEST=1" in latest and "constraints.txt" not in latest.split("set -euo")[1]
    assert os.access(CI / "run-latest", os.X_OK) and os.access(CI / "run", os.X_OK)
    # the branch that upgrades is the one run-latest selects, and it does not pass the pins
    upgrade = run.split('if [ "${HIERCON_CI_LATEST:-0}" = 1 ]; then', 1)[1].split("else", 1)[0]
    assert "--upgrade" in upgrade and "-c .ci/constraints.txt" not in upgrade
