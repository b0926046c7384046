"""Guards of the fast inner loop (``python -m pytest -m "not slow"``): it still reaches every module of the
package, and the session's set cache is private.

Coverage is judged statically, by import (no coverage tool, nothing run): a module counts as reached when a
test file imports it where a non-slow test runs it — at module level of a file that holds a non-slow test,
or inside a function not marked ``slow`` — or when a reached package module imports it (the closure over
the package's own imports, parents included: importing ``a.b.c`` runs ``a`` and ``a.b``; lazy imports in
functions count, and ``importlib.import_module(f"pkg.{name}")`` counts as every module of ``pkg``: the CLI's
and the benchmarks' dispatch). So a module is missing when nothing a fast test imports leads to it — a
module only the slow tests (or nothing) reach.
"""

from __future__ import annotations

import ast
import os
import re
import tempfile
from collections.abc import Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "hiercon_mj"
TESTS = ROOT / "tests"


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def package_modules() -> dict[str, Path]:
    """Every module of the package: dotted name → file."""
    return {_module_name(p): p for p in sorted(PKG.rglob("*.py"))}


def _is_slow(decorators: list[ast.expr]) -> bool:
    return any("mark.slow" in ast.unparse(d) for d in decorators)


def _imported(node: ast.Import | ast.ImportFrom, here: str, modules: dict[str, Path]) -> Iterator[str]:
    """Dotted names an import statement loads (``from a import b`` loads ``a.b`` too when it is a module)."""
    if isinstance(node, ast.Import):
        for alias in node.names:
            yield alias.name
        return
    if node.level:  # relative: resolved against the importing module's package
        base = here.split(".")
        if modules.get(here, Path()).name != "__init__.py":
            base = base[:-1]
        base = base[: len(base) - node.level + 1]
        mod = ".".join([*base, *([node.module] if node.module else [])])
    else:
        mod = node.module or ""
    yield mod
    for alias in node.names:
        if f"{mod}.{alias.name}" in modules:
            yield f"{mod}.{alias.name}"


def _with_parents(name: str) -> Iterator[str]:
    parts = name.split(".")
    for k in range(1, len(parts) + 1):
        yield ".".join(parts[:k])


def _module_level_imports(tree: ast.Module) -> Iterator[ast.Import | ast.ImportFrom]:
    """Imports that run when the module is imported (top level, also under ``if``/``try`` blocks)."""
    todo: list[ast.stmt] = list(tree.body)
    while todo:
        node = todo.pop()
        if isinstance(node, ast.Import | ast.ImportFrom):
            yield node
        elif isinstance(node, ast.If | ast.Try | ast.With):
            todo.extend(ast.iter_child_nodes(node))  # type: ignore[arg-type]


def fast_imports(modules: dict[str, Path], tests: Path = TESTS) -> dict[str, set[str]]:
    """Test file stem → the names it imports where a non-slow test runs them."""
    out: dict[str, set[str]] = {}
    for path in sorted(tests.glob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        file_slow = any(isinstance(n, ast.Assign) and any(getattr(t, "id", "") == "pytestmark" for t in n.targets)
                        and "mark.slow" in ast.unparse(n.value) for n in tree.body)
        if file_slow:
            continue
        tests = [n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name.startswith("test")]
        classes = [n for n in tree.body if isinstance(n, ast.ClassDef) and n.name.startswith("Test")]
        fast_tests = [f for f in tests if not _is_slow(f.decorator_list)]
        fast_tests += [c for c in classes if not _is_slow(c.decorator_list)]
        names: set[str] = set()
        if fast_tests or path.name == "conftest.py":
            for node in _module_level_imports(tree):
                names.update(_imported(node, path.stem, modules))
        for fn in tree.body:  # helpers, fixtures and non-slow tests (slow ones are skipped whole)
            if isinstance(fn, ast.FunctionDef | ast.ClassDef) and not _is_slow(fn.decorator_list):
                for node in ast.walk(fn):
                    if isinstance(node, ast.Import | ast.ImportFrom):
                        names.update(_imported(node, path.stem, modules))
        out[path.stem] = names
    return out


_FROM = re.compile(r"^\s*from\s+([\w.]+)\s+import\s+(\([^)]*\)|[^\n#]+)", re.M)
_IMPORT = re.compile(r"^\s*import\s+([\w., ]+)", re.M)
_DYNAMIC = re.compile(r"import_module\(\s*f[\"']([\w.]+)\{")


def package_imports(path: Path, modules: dict[str, Path]) -> set[str]:
    """Names a package module imports anywhere (regex over its source: the package uses absolute imports
    only), and every module of ``pkg`` for ``import_module(f"pkg.{...}")``."""
    src = path.read_text(encoding="utf-8")
    out: set[str] = set()
    for mod, names in _FROM.findall(src):
        out.add(mod)
        for name in re.findall(r"\w+", names):
            if f"{mod}.{name}" in modules:
                out.add(f"{mod}.{name}")
    for names in _IMPORT.findall(src):
        out.update(n.split(" as ")[0].strip() for n in names.split(","))
    for prefix in _DYNAMIC.findall(src):
        out.update(m for m in modules if m.startswith(prefix))
    return out


def reached_by_fast_tests() -> tuple[set[str], dict[str, Path]]:
    """The package modules a ``-m "not slow"`` session reaches by import (module docstring)."""
    modules = package_modules()
    per_file = fast_imports(modules)
    todo = [n for names in per_file.values() for n in names]
    seen: set[str] = set()
    helpers: set[str] = set()
    while todo:
        name = todo.pop()
        if name in per_file:  # a test helper module: its module-level imports run too
            if name not in helpers:
                helpers.add(name)
                todo.extend(per_file[name])
            continue
        for full in _with_parents(name):
            if full in seen or full not in modules:
                continue
            seen.add(full)
            todo.extend(package_imports(modules[full], modules))
    return seen, modules


def test_every_package_module_is_imported_by_a_fast_test() -> None:
    seen, modules = reached_by_fast_tests()
    missing = sorted(set(modules) - seen)
    assert not missing, f"modules no non-slow test imports (give each a unit test): {missing}"


def test_the_guard_sees_a_module_only_slow_tests_import(tmp_path: Path) -> None:
    """The guard's own rules on planted test files: imports in a ``@pytest.mark.slow`` test, or anywhere in a
    file marked slow as a whole, are not counted; imports in a plain test, a helper, or at module level of a
    file with a fast test are."""
    modules = {f"hiercon_mj.{m}": Path(f"{m}.py") for m in "abcdef"}
    (tmp_path / "test_mixed.py").write_text(
        "import pytest\nfrom hiercon_mj import e\n\n"
        "@pytest.mark.slow\ndef test_x():\n    import hiercon_mj.a\n\n"
        "def test_y():\n    from hiercon_mj import b\n\n"
        "def _helper():\n    import hiercon_mj.c\n")
    (tmp_path / "test_all_slow.py").write_text(
        "import pytest\nimport hiercon_mj.d\n\npytestmark = pytest.mark.slow\n\ndef test_z():\n"
        "    import hiercon_mj.f\n")
    got = fast_imports(modules, tmp_path)
    assert got["test_mixed"] >= {"hiercon_mj.b", "hiercon_mj.c", "hiercon_mj.e"}
    assert "hiercon_mj.a" not in got["test_mixed"]
    assert "test_all_slow" not in got


def test_the_session_uses_a_private_set_cache() -> None:
    """``tests/conftest.py`` points ``$HIERCON_CACHE`` at a fresh temporary folder for the session (or at
    ``$HIERCON_TEST_CACHE`` when the user asks for one): never the user's ``~/.cache/hiercon_mj``."""
    from hiercon_mj.sets import default_cache_dir

    cache = default_cache_dir()
    assert cache != Path.home() / ".cache" / "hiercon_mj"
    own = os.environ.get("HIERCON_TEST_CACHE")
    if own:
        assert cache == Path(own)
    else:
        assert cache.parent == Path(tempfile.gettempdir()) and cache.name.startswith("hiercon-test-cache-")
        assert cache.is_dir()
