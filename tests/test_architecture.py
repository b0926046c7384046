"""The package's layering (hiercon_mj/docs/pages/architecture.md, "Layering"): no upward import, no cycle
between subpackages.

Every ``import`` / ``from ... import`` in every module of ``hiercon_mj`` counts — module level and inside
functions alike; only ``if TYPE_CHECKING:`` blocks are left out (annotations, never run). The floors are
written here, from the bottom up, as that page draws them:

    0  errors, config, and neutral types: workspace geometry and labels (planning.workspace and the
       config dataclasses it reads, planning.config), wheel speeds and the Elisa-3 speed codec (wheels),
       the worker thread (worker), the package's data files (resources)
    1  spec, sets (on workspace geometry)
    2  planning (takes the allowed transitions as an input), mpc (uses sets), tracking, contracts
    3  sim, drivers
    4  the experiment schema (experiment; composes the layers' configs, imports no driver code)
    5  runtime (joins layers and drivers)
    6  experiments (studies), viz
    7  commands, bench, cli

A module imports only from its own floor or below. On top of the floors: no two units (subpackages, or
top-level modules) may reach each other (no cycle in the unit graph); tracking and sim import nothing from
drivers; planning does not import sets; the experiment schema imports from drivers only their plain
config (drivers.lab_config) and the registry.
"""

from __future__ import annotations

import ast
import dataclasses
import subprocess
import sys
import textwrap
from pathlib import Path

import networkx as nx
import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "hiercon_mj"

#: unit -> floor. A unit is a subpackage (``hiercon_mj.sets``) or a top-level module
#: (``hiercon_mj.experiment``); the modules in NEUTRAL are units of their own.
FLOORS: dict[str, int] = {
    "hiercon_mj": 0, "hiercon_mj.errors": 0, "hiercon_mj.config": 0, "hiercon_mj.wheels": 0,
    "hiercon_mj.worker": 0, "hiercon_mj.resources": 0, "hiercon_mj.palette": 0,
    "hiercon_mj.planning.workspace": 0, "hiercon_mj.planning.config": 0,
    "hiercon_mj.spec": 1, "hiercon_mj.sets": 1,
    "hiercon_mj.planning": 2, "hiercon_mj.mpc": 2, "hiercon_mj.tracking": 2, "hiercon_mj.contracts": 2,
    "hiercon_mj.sim": 3, "hiercon_mj.drivers": 3,
    "hiercon_mj.experiment": 4,
    "hiercon_mj.runtime": 5,
    "hiercon_mj.experiments": 6, "hiercon_mj.viz": 6,
    "hiercon_mj.commands": 7, "hiercon_mj.bench": 7, "hiercon_mj.cli": 7, "hiercon_mj.api": 7,
}
#: Modules that live inside a subpackage but sit on the neutral floor (their own unit).
NEUTRAL = ("hiercon_mj.planning.workspace", "hiercon_mj.planning.config")

#: (importer unit, imported unit) pairs the floors allow but the architecture page rules out.
FORBIDDEN: dict[tuple[str, str], str] = {
    ("hiercon_mj.tracking", "hiercon_mj.drivers"): "tracking imports nothing from drivers (use hiercon_mj.wheels)",
    ("hiercon_mj.sim", "hiercon_mj.drivers"): "sim imports nothing from drivers (use hiercon_mj.wheels)",
    ("hiercon_mj.planning", "hiercon_mj.sets"): "planning takes the allowed transitions as an input",
}
#: What the experiment schema may take from the drivers (no driver code).
SCHEMA_FROM_DRIVERS = ("hiercon_mj.drivers", "hiercon_mj.drivers.lab_config", "hiercon_mj.drivers.registry",
                       "hiercon_mj.drivers.base")

#: The package root re-exports the notebook API (the top floor) through a PEP 562 ``__getattr__``: imported on
#: first attribute use only, never by ``import hiercon_mj`` or by any layer.
FACADE: tuple[tuple[str, str], ...] = (("hiercon_mj", "hiercon_mj.api"),)

#: Known violations another change removes; each must still exist (a fixed one must leave this list).
PENDING: dict[tuple[str, str], str] = {
}


@dataclasses.dataclass(frozen=True)
class Edge:
    """One import: ``module`` (file ``path``, line ``line``) imports ``target``."""

    module: str
    target: str
    path: str
    line: int

    def __str__(self) -> str:
        return f"{self.path}:{self.line}: {self.module} imports {self.target}"


def module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


class _Imports(ast.NodeVisitor):
    def __init__(self, module: str, is_package: bool) -> None:
        self.module, self.is_package = module, is_package
        self.found: list[tuple[str, int]] = []

    def visit_If(self, node: ast.If) -> None:
        if _is_type_checking(node.test):
            for child in node.orelse:  # the else branch does run
                self.visit(child)
            return
        self.generic_visit(node)

    def visit_Import(self, node: ast.Import) -> None:
        self.found += [(a.name, node.lineno) for a in node.names]

    def visit_ImportFrom(self, node: ast.ImportFrom) -> None:
        if node.level:
            base = self.module.split(".") if self.is_package else self.module.split(".")[:-1]
            base = base[: len(base) - (node.level - 1)]
            mod = ".".join([*base, *([node.module] if node.module else [])])
        else:
            mod = node.module or ""
        # `from pkg import name`: name may be a submodule; count the most specific existing module
        self.found += [(f"{mod}.{a.name}", node.lineno) for a in node.names] or [(mod, node.lineno)]


def package_modules(root: Path) -> dict[str, Path]:
    return {module_name(p, root): p for p in sorted(root.rglob("*.py"))}


def imports(root: Path = PACKAGE) -> list[Edge]:
    """Every import inside ``root``'s package of a module of the same package (TYPE_CHECKING aside)."""
    mods = package_modules(root)
    top = root.name
    edges = []
    for mod, path in mods.items():
        v = _Imports(mod, path.name == "__init__.py")
        v.visit(ast.parse(path.read_text(encoding="utf-8"), filename=str(path)))
        for target, line in v.found:
            if target != top and not target.startswith(top + "."):
                continue
            while target not in mods and "." in target:  # `from m import function` -> m
                target = target.rsplit(".", 1)[0]
            edges.append(Edge(mod, target, path.relative_to(root.parent).as_posix(), line))
    return edges


def unit_of(module: str) -> str:
    for n in NEUTRAL:
        if module == n or module.startswith(n + "."):
            return n
    parts = module.split(".")
    return ".".join(parts[:2]) if len(parts) > 1 else parts[0]


def violations(edges: list[Edge]) -> list[str]:
    """Upward imports and forbidden pairs, as readable lines (empty when the layering holds)."""
    out = []
    for e in edges:
        a, b = unit_of(e.module), unit_of(e.target)
        if a == b:
            continue
        if a not in FLOORS or b not in FLOORS:
            out.append(f"{e}: unit {a if a not in FLOORS else b!r} has no floor in tests/test_architecture.py")
            continue
        if (e.module, b) in PENDING or (e.module, b) in FACADE:
            continue
        if FLOORS[b] > FLOORS[a]:
            out.append(f"{e}: upward import (floor {FLOORS[a]} {a} -> floor {FLOORS[b]} {b})")
        elif (a, b) in FORBIDDEN:
            out.append(f"{e}: {FORBIDDEN[(a, b)]}")
        elif a == "hiercon_mj.experiment" and b == "hiercon_mj.drivers" and e.target not in SCHEMA_FROM_DRIVERS:
            out.append(f"{e}: the experiment schema imports no driver code (only {', '.join(SCHEMA_FROM_DRIVERS)})")
    return out


def unit_cycles(edges: list[Edge]) -> list[list[str]]:
    g = nx.DiGraph()
    for e in edges:
        a, b = unit_of(e.module), unit_of(e.target)
        if a != b and (e.module, b) not in PENDING:
            g.add_edge(a, b)
    return [sorted(c) for c in nx.strongly_connected_components(g) if len(c) > 1]


def test_every_unit_has_a_floor() -> None:
    units = {unit_of(m) for m in package_modules(PACKAGE)} - {"hiercon_mj.__main__"}
    assert units <= set(FLOORS), f"units without a floor: {sorted(units - set(FLOORS))}"


def test_no_upward_import() -> None:
    bad = violations(imports())
    assert not bad, "layering broken:\n" + "\n".join(bad)


def test_no_cycle_between_subpackages() -> None:
    cycles = unit_cycles(imports())
    assert not cycles, f"subpackages that reach each other: {cycles}"


def test_pending_exceptions_are_still_needed() -> None:
    present = {(e.module, unit_of(e.target)) for e in imports()}
    stale = [k for k in PENDING if k not in present]
    assert not stale, f"these PENDING exceptions are fixed; remove them from tests/test_architecture.py: {stale}"


# -- the checker itself: planted violations in a throw-away package ----------------------------------------
def _package(tmp: Path, files: dict[str, str]) -> Path:
    root = tmp / "hiercon_mj"
    for rel, text in files.items():
        p = root / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(textwrap.dedent(text), encoding="utf-8")
    return root


@pytest.mark.parametrize(("files", "expected"), [
    ({"sets/a.py": "def f():\n    from hiercon_mj.runtime.setup import make_driver\n"}, "upward import"),
    ({"tracking/w.py": "from hiercon_mj.drivers.base import WheelSpeeds\n"}, "upward import"),
    ({"sim/r.py": "from hiercon_mj.drivers.base import WheelSpeeds\n"}, "sim imports nothing from drivers"),
    ({"planning/p.py": "def f():\n    from hiercon_mj.sets import compute_sets\n"}, "planning takes the allowed"),
    ({"experiment.py": "from hiercon_mj.drivers.lab import LabConfig\n"}, "imports no driver code"),
    ({"drivers/x.py": "from ..runtime import setup\n"}, "upward import"),  # relative imports count too
    ({"mpc/x.py": "import hiercon_mj.viz.figures\n"}, "upward import"),
])
def test_planted_upward_imports_are_caught(tmp_path: Path, files: dict[str, str], expected: str) -> None:
    root = _package(tmp_path, {"__init__.py": "", "runtime/__init__.py": "", "runtime/setup.py": "",
                               "drivers/__init__.py": "", "drivers/base.py": "", "drivers/lab.py": "",
                               "viz/__init__.py": "", "viz/figures.py": "", "sets/__init__.py": "", **files})
    bad = violations(imports(root))
    assert any(expected in line for line in bad), bad


def test_type_checking_imports_are_left_out(tmp_path: Path) -> None:
    root = _package(tmp_path, {"__init__.py": "", "runtime/__init__.py": "", "sets/__init__.py": "",
                               "sets/a.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
                                            "    import hiercon_mj.runtime\nelse:\n    pass\n"})
    assert violations(imports(root)) == []


def test_a_planted_cycle_is_caught(tmp_path: Path) -> None:
    root = _package(tmp_path, {"__init__.py": "", "sim/__init__.py": "", "drivers/__init__.py": "",
                               "drivers/m.py": "import hiercon_mj.sim\n",
                               "sim/s.py": "def f():\n    import hiercon_mj.drivers.m\n"})
    assert unit_cycles(imports(root)) == [["hiercon_mj.drivers", "hiercon_mj.sim"]]


@pytest.mark.slow
def test_loading_an_experiment_loads_no_driver_code() -> None:
    code = ("import sys; import hiercon_mj.experiment as e; e.load_experiment(sys.argv[1]); "
            "bad = sorted(m for m in sys.modules if m.startswith(('hiercon_mj.drivers.', 'hiercon_mj.runtime', "
            "'hiercon_mj.experiments', 'hiercon_mj.viz', 'usb', 'mujoco')) and m not in "
            "('hiercon_mj.drivers.base', 'hiercon_mj.drivers.lab_config', 'hiercon_mj.drivers.registry')); "
            "print(bad); sys.exit(1 if bad else 0)")
    lab_file = PACKAGE.parent / "experiments" / "lab_case1.toml"
    r = subprocess.run([sys.executable, "-c", code, str(lab_file)], capture_output=True, text=True,
                       cwd=PACKAGE.parent, check=False)
    assert r.returncode == 0, r.stdout + r.stderr
