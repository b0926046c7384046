"""The runtime's cell-membership cache answers exactly what the full half-plane test answers."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hiercon_mj.experiment import load_experiment
from hiercon_mj.runtime.cells import CellIndex
from hiercon_mj.runtime.runner import with_run_options
from hiercon_mj.runtime.setup import build_components

ROOT = Path(__file__).resolve().parents[1]


def test_cell_cache_equals_the_full_test_on_random_walks() -> None:
    exp = with_run_options(load_experiment(ROOT / "experiments" / "thesis_ch7.toml"), driver="ideal")
    comps = build_components(exp, base_dir=ROOT / "experiments")
    h = CellIndex(comps.workspace, comps.sets)
    rng = np.random.default_rng(7)
    names = list(comps.workspace.names)
    hits = 0
    for walk in range(30):
        x, y = rng.uniform(0.0, 1.25), rng.uniform(0.0, 1.0)
        step = 10.0 ** rng.uniform(-6, -1)
        current = h.cell_of(x, y)
        cache = None
        for _ in range(400):
            x, y = x + rng.normal(0, step), y + rng.normal(0, step)
            if rng.random() < 0.01:  # a teleport (forced deviation)
                x, y = rng.uniform(-0.05, 1.3), rng.uniform(-0.05, 1.05)
            hint = (current, *rng.choice(names, 2))
            expected = h.cell_of(x, y, hint)
            hits += cache is not None and cache[0] == current and (x - cache[1]) ** 2 + (y - cache[2]) ** 2 < cache[3]
            got, cache = h.cell_cached(cache, current, x, y, hint)
            assert got == expected, (walk, x, y, hint)
            current = got
    assert hits > 1000, "the cache should answer most ticks of a slow walk"
