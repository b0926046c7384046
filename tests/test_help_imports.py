"""Every ``hiercon ... --help`` imports no heavy module (issue 28, item 3).

``hiercon plan --help`` used to take 5.5 s (19× ``python -c "import numpy"``) because ``commands/plan.py``
imported the experiment schema and the planner set-up at module level, and ``demo``/``run`` loaded numpy
through ``hiercon_mj/drivers/__init__.py`` for the ``--driver`` choices. Not a timed test: each help runs in
a fresh interpreter and the test asserts that none of the heavy packages below is in ``sys.modules`` after
argparse printed the help — a module-level import of any of them (or of a module that imports one) in a
command module fails it, on any machine, however fast.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from hiercon_mj.cli import COMMANDS, build_parser

ROOT = Path(__file__).resolve().parents[1]
ENV = dict(os.environ, PYTHONPATH=str(ROOT))

#: The packages a ``--help`` must not load (the issue's list: each costs from 0.1 s to seconds to import).
HEAVY = ("numpy", "scipy", "mujoco", "casadi", "spot", "matplotlib", "pandas", "pyarrow", "polytope", "shapely",
         "dm_control", "networkx", "optuna", "control")

#: Runs ``main(argv + ["--help"])`` and prints the top-level names of the heavy modules then loaded.
PROBE = """
import json, sys
from hiercon_mj.cli import main
try:
    main(json.loads(sys.argv[1]) + ["--help"])
except SystemExit:
    pass
heavy = set(json.loads(sys.argv[2]))
print("HEAVY " + json.dumps(sorted({m.split(".")[0] for m in sys.modules if m.split(".")[0] in heavy})))
"""


def _subcommands(parser: argparse.ArgumentParser, prefix: tuple[str, ...]) -> list[tuple[str, ...]]:
    """``prefix`` and every nested subcommand path below ``parser`` (``lab check``, ``study contracts``)."""
    out = [prefix]
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, child in action.choices.items():
                out += _subcommands(child, (*prefix, name))
    return out


def _all_commands() -> list[tuple[str, ...]]:
    paths: list[tuple[str, ...]] = [()]  # `hiercon --help` itself
    for name in COMMANDS:
        parser = build_parser([name])
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        paths += _subcommands(sub.choices[name], (name,))
    return paths


ARGVS = _all_commands()


def test_every_command_and_nested_subcommand_is_probed() -> None:
    """The enumeration reaches every command and the nested ones (a parser change cannot hide one)."""
    assert {p[0] for p in ARGVS if p} == set(COMMANDS)
    for nested in (("lab", "check"), ("lab", "run"), ("lab", "soak"), ("scenarios", "generate"),
                   ("study", "contracts")):
        assert nested in ARGVS, nested


@pytest.mark.parametrize("argv", ARGVS, ids=lambda p: " ".join(p) or "hiercon")
def test_help_imports_no_heavy_module(argv: tuple[str, ...]) -> None:
    res = subprocess.run([sys.executable, "-c", PROBE, json.dumps(list(argv)), json.dumps(HEAVY)],
                         capture_output=True, text=True, env=ENV, timeout=120)
    assert res.returncode == 0, res.stderr
    assert "usage: hiercon" in res.stdout, res.stdout + res.stderr  # the help was printed
    line = next(x for x in res.stdout.splitlines() if x.startswith("HEAVY "))
    loaded = json.loads(line[len("HEAVY "):])
    assert loaded == [], f"`hiercon {' '.join(argv)} --help` imported {loaded}"


def test_the_probe_sees_a_heavy_import() -> None:
    """The probe itself can fail: a heavy package imported in the interpreter shows up in its report."""
    probe = "import numpy\n" + PROBE
    res = subprocess.run([sys.executable, "-c", probe, json.dumps(["plan"]), json.dumps(HEAVY)],
                         capture_output=True, text=True, env=ENV, timeout=120)
    assert '"numpy"' in res.stdout, res.stdout + res.stderr
