"""The documentation site (``hiercon_mj/docs/``) builds with ``mkdocs build --strict``: the CI check of the docs.

A broken link between pages, a missing anchor, a README section that a page includes (``--8<--``) but that is
gone, or an API reference (``::: module``) that mkdocstrings cannot resolve is a warning, and ``--strict``
turns every warning into a failed build. A second build plants a broken link and a broken anchor in a copy of
the pages and checks that the build fails naming both (so the check itself can fail). Skipped, with the
reason, only when MkDocs or its plugins are not installed (they come with the ``test`` extra).
"""

from __future__ import annotations

import importlib.util
import os
import re
import shutil
import subprocess
import sys
import unicodedata
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "hiercon_mj" / "docs" / "mkdocs.yml"
PAGES = ROOT / "hiercon_mj" / "docs" / "pages"
ENV = dict(os.environ, PYTHONPATH=str(ROOT), NO_MKDOCS_2_WARNING="1")

_MISSING = [m for m in ("mkdocs", "material", "mkdocstrings", "mkdocstrings_handlers.python")
            if importlib.util.find_spec(m.split(".")[0]) is None
            or (m == "mkdocstrings_handlers.python" and importlib.util.find_spec(m) is None)]
needs_mkdocs = pytest.mark.skipif(bool(_MISSING), reason=f"MkDocs not installed ({', '.join(_MISSING)}): "
                                "pip install -e '.[test]' brings mkdocs, mkdocs-material and mkdocstrings[python]")


def _build(site: Path, docs_dir: Path | None = None) -> subprocess.CompletedProcess[str]:
    """``mkdocs build --strict`` from the repository root (pages include README sections by that path)."""
    code = ("import logging, sys\nfrom mkdocs.commands.build import build\nfrom mkdocs.config import load_config\n"
            "logging.basicConfig(level=logging.WARNING)\n"
            "kw = {'docs_dir': sys.argv[3]} if len(sys.argv) > 3 else {}\n"
            "build(load_config(config_file=sys.argv[1], site_dir=sys.argv[2], strict=True, **kw))\n")
    argv = [sys.executable, "-c", code, str(CONFIG), str(site)] + ([str(docs_dir)] if docs_dir else [])
    return subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, env=ENV, timeout=600)


@needs_mkdocs
def test_the_site_builds_strictly(tmp_path: Path) -> None:
    site = tmp_path / "site"
    res = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-f", str(CONFIG), "-d", str(site)],
                         cwd=ROOT, capture_output=True, text=True, env=ENV, timeout=600)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "WARNING" not in res.stderr, res.stderr
    # every page of the nav was written
    for page in sorted(PAGES.rglob("*.md")):
        rel = page.relative_to(PAGES).with_suffix("")
        out = site / ("index.html" if rel.name == "index" and rel.parent == Path() else
                      rel.parent / "index.html" if rel.name == "index" else rel / "index.html")
        assert out.is_file(), f"{page.relative_to(ROOT)} was not built"
    # the README sections the pages include arrived (the exit-code table's last row, the quick start)
    assert "the reader of the output went away" in (site / "commands" / "index.html").read_text(encoding="utf-8")
    assert "The first line installs the package" in (site / "index.html").read_text(encoding="utf-8")
    # mkdocstrings rendered the theorems of hiercon_mj/tracking/start.py and contracts/goto.py, and the API
    contracts = (site / "contracts" / "index.html").read_text(encoding="utf-8")
    assert "level-set bound" in contracts and "Within a period" in contracts
    assert 'id="hiercon_mj.drivers.base.Driver"' in (site / "api" / "drivers" / "index.html").read_text(
        encoding="utf-8")
    # the generated experiment-file reference is in the site, with its sections
    assert 'id="lab-mocap-transform"' in (site / "experiment-file" / "index.html").read_text(encoding="utf-8")


@needs_mkdocs
@pytest.mark.slow
def test_a_broken_link_or_anchor_fails_the_build(tmp_path: Path) -> None:
    docs = tmp_path / "pages"
    shutil.copytree(PAGES, docs)  # symbolic links (figures/) are copied as the files they point to
    with (docs / "findings.md").open("a", encoding="utf-8") as f:
        f.write("\nSee [a page that is not there](no-such-page.md) and [an anchor](contracts.md#no-such-anchor).\n")
    res = _build(tmp_path / "site", docs)
    out = res.stdout + res.stderr
    assert res.returncode != 0, out
    assert "no-such-page.md" in out and "no-such-anchor" in out, out


def _heading_ids(page: Path) -> set[str]:
    """The ids MkDocs gives the headings of ``page``: an explicit ``{ #id }`` (attr_list), else the slug of
    Python-Markdown's toc extension (``markdown/extensions/toc.py``, ``slugify``: NFKD to ASCII, drop what is not
    a word character, space or hyphen, strip, lowercase, runs of spaces and hyphens to one ``-``)."""
    ids = set()
    in_code = False
    for line in page.read_text(encoding="utf-8").splitlines():
        if line.startswith("```"):
            in_code = not in_code
        m = None if in_code else re.match(r"^#{1,6} (.*?)\s*$", line)
        if not m:
            continue
        explicit = re.search(r"\{\s*#([\w-]+)\s*\}$", m.group(1))
        if explicit:
            ids.add(explicit.group(1))
            continue
        text = unicodedata.normalize("NFKD", m.group(1).replace("`", "")).encode("ascii", "ignore").decode("ascii")
        ids.add(re.sub(r"[-\s]+", "-", re.sub(r"[^\w\s-]", "", text).strip().lower()))
    return ids


def test_the_readmes_links_into_the_site_resolve() -> None:
    """README.md links to the site's pages by path (they render on any forge): each file and anchor exists."""
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    targets = re.findall(r"\]\(([^)#\s]+\.md)(?:#([\w-]+))?\)", readme)
    assert len({t for t, _ in targets}) >= 14, targets  # every page of the site is linked
    for path, anchor in targets:
        page = ROOT / path
        assert page.is_file(), f"README.md links to {path}, which does not exist"
        if anchor:
            assert anchor in _heading_ids(page), f"README.md links to {path}#{anchor}: no such heading"
    for anchor in re.findall(r"\]\(#([\w-]+)\)", readme):  # the table of contents
        assert anchor in _heading_ids(ROOT / "README.md"), f"README.md's contents link #{anchor}: no such heading"
