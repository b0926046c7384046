#!/usr/bin/env python3
"""Write (or check) ``.ci/constraints.txt``: the installed version of every package in the dependency closure
of ``pyproject.toml`` (its dependencies and the ``test``, ``lab`` and ``sweep`` extras, followed through each
installed package's own requirements), one ``name==version`` a line.

    python3 .ci/constraints.py            # print the pins of this environment
    python3 .ci/constraints.py --write    # rewrite .ci/constraints.txt from this environment
    python3 .ci/constraints.py --check    # exit 1 when a package of the closure is unpinned or at another version

``pyproject.toml`` keeps ranges (what the package supports); the constraints file pins what CI tests
(``.ci/run`` installs with ``-c .ci/constraints.txt``); ``.ci/run-latest`` installs the newest releases.
"""

from __future__ import annotations

import sys
import tomllib
from importlib import metadata
from pathlib import Path

from packaging.markers import default_environment
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parents[1]
CONSTRAINTS = ROOT / ".ci" / "constraints.txt"
EXTRAS = ("test", "lab", "sweep")
HEADER = ("# Pinned versions CI installs (`pip install -c .ci/constraints.txt -e '.[test,lab]'`), written by\n"
          "# `python3 .ci/constraints.py --write` from a tested environment; pyproject.toml keeps the ranges.\n")


def top_requirements(pyproject: Path = ROOT / "pyproject.toml") -> list[Requirement]:
    """The project's requirements: its dependencies and those of the extras in :data:`EXTRAS`."""
    project = tomllib.loads(pyproject.read_text(encoding="utf-8"))["project"]
    reqs = list(project["dependencies"])
    for e in EXTRAS:
        reqs += project.get("optional-dependencies", {}).get(e, [])
    return [Requirement(r) for r in reqs]


def _applies(req: Requirement, extras: set[str]) -> bool:
    if req.marker is None:
        return True
    env = default_environment()
    return any(req.marker.evaluate({**env, "extra": x}) for x in (extras or {""}))


def closure(reqs: list[Requirement]) -> dict[str, str]:
    """Canonical name → installed version of every package ``reqs`` need, transitively.

    Raises:
        SystemExit: a required package is not installed (named).
    """
    found: dict[str, str] = {}
    todo = list(reqs)
    seen: set[tuple[str, frozenset[str]]] = set()
    while todo:
        req = todo.pop()
        name = canonicalize_name(req.name)
        key = (name, frozenset(req.extras))
        if key in seen:
            continue
        seen.add(key)
        try:
            dist = metadata.distribution(req.name)
        except metadata.PackageNotFoundError:
            raise SystemExit(f"constraints: {req.name!r} (required as {str(req)!r}) is not installed") from None
        found[name] = dist.version
        for sub in dist.requires or []:
            r = Requirement(sub)
            if _applies(r, set(req.extras)):
                todo.append(r)
    return dict(sorted(found.items()))


def read_pins(path: Path) -> dict[str, str]:
    """Canonical name → pinned version of a constraints file (comments and blank lines skipped).

    Raises:
        SystemExit: a line that is not ``name==version``, or a package pinned twice (named).
    """
    pins: dict[str, str] = {}
    for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        name, sep, version = line.partition("==")
        if not sep or not name.strip() or not version.strip() or any(c in version for c in "<>=!~,; "):
            raise SystemExit(f"{path.name}:{n}: not `name==version`: {line!r}")
        key = canonicalize_name(name.strip())
        if key in pins:
            raise SystemExit(f"{path.name}:{n}: {key!r} is pinned twice")
        pins[key] = version.strip()
    return pins


def differences(installed: dict[str, str], pinned: dict[str, str]) -> list[str]:
    """What differs between this environment's closure and the pins: a package of the closure that is not
    pinned, or installed at another version (pins this platform does not need are not differences)."""
    out = []
    for name, version in installed.items():
        if name not in pinned:
            out.append(f"{name}=={version} is installed but not pinned")
        elif pinned[name] != version:
            out.append(f"{name} is {version}, pinned {pinned[name]}")
    return out


def render(pins: dict[str, str]) -> str:
    return HEADER + "".join(f"{n}=={v}\n" for n, v in pins.items())


def main(argv: list[str]) -> int:
    pins = closure(top_requirements())
    text = render(pins)
    if "--write" in argv:
        CONSTRAINTS.write_text(text, encoding="utf-8")
        print(f"wrote {CONSTRAINTS.relative_to(ROOT)} ({text.count('==')} pins)")
        return 0
    if "--check" in argv:
        diff = differences(pins, read_pins(CONSTRAINTS))
        for line in diff:
            print(f"constraints: {line}", file=sys.stderr)
        return 1 if diff else 0
    sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
