"""Files shipped with the package: the MJCF robot model and the scenario (experiment) files.

One copy of each: the repository's top-level ``models/`` and ``experiments/`` folders (the design card
fixes them). The package reaches them as package data under ``hiercon_mj/_data/`` — two symbolic links in
the source tree (``_data/models -> ../../models``, ``_data/experiments -> ../../experiments``), which the
wheel build follows, so an installed wheel holds real copies at the same place. Either way the files are
found with :mod:`importlib.resources`, never by walking parent folders::

    from hiercon_mj.resources import model_path, scenario_path
    model_path()                 # .../hiercon_mj/_data/models/elisa3.xml
    scenario_path("thesis_ch7")  # .../hiercon_mj/_data/experiments/thesis_ch7.toml
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from hiercon_mj.errors import ConfigError

__all__ = ["data_root", "model_path", "scenario_names", "scenario_path"]


def data_root() -> Path:
    """The package's data folder (``hiercon_mj/_data``) as a file-system path.

    Raises:
        ConfigError: the package is not installed as plain files (e.g. run from a zip archive).
    """
    root = resources.files("hiercon_mj") / "_data"
    if not isinstance(root, Path):
        raise ConfigError(f"hiercon_mj's data files must be plain files on disk, got {root!r}")
    return root


def model_path(name: str = "elisa3.xml") -> Path:
    """The shipped MJCF file ``models/<name>``.

    Raises:
        ConfigError: no such file (the shipped models are listed).
    """
    path = data_root() / "models" / name
    if not path.is_file():
        known = sorted(p.name for p in (data_root() / "models").glob("*.xml"))
        raise ConfigError(f"no shipped model {name!r} (shipped: {', '.join(known) or 'none'})")
    return path


def scenario_names() -> tuple[str, ...]:
    """Names (without ``.toml``) of the shipped experiment files, sorted."""
    return tuple(sorted(p.stem for p in (data_root() / "experiments").glob("*.toml")))


def scenario_path(name: str = "thesis_ch7") -> Path:
    """The shipped experiment file ``experiments/<name>.toml`` (``name`` may end in ``.toml``).

    Raises:
        ConfigError: no such scenario (the shipped ones are listed).
    """
    stem = name[:-5] if name.endswith(".toml") else name
    path = data_root() / "experiments" / f"{stem}.toml"
    if not path.is_file():
        raise ConfigError(f"no shipped scenario {stem!r} (shipped: {', '.join(scenario_names())})")
    return path
