r"""The contract envelope: the largest robot imperfection for which each contract still holds.

For a scenario, a tracking mode and a knob (``knobs.asymmetry``: the left wheel turns (1 − a) times as fast
as commanded; ``knobs.command_latency`` [s]), :func:`contract_envelope` finds by bisection the largest value
x in [low, high] at which a contract holds on *every* seed, for each of P1 (the thesis tube; in hardware
mode P1.hw, the go-to-point's own promise), P2, P3 and the specification. Every run is one sweep point
(:func:`hiercon_mj.experiments.points.run_point`, the sweep machinery: same overrides, same rows), and
runs are cached, so the contracts' bisections share them. The four bisections advance together, one
round at a time: a round runs the distinct midpoints of the brackets still open (their seeds in parallel
with ``workers``), so the number of rounds is known up front (:func:`rounds`) and so is the progress's total.

A knob the simulator quantizes is bisected on its grid: the command latency is a whole number of physics
steps (``sim.timestep``), so midpoints are rounded to it and a bracket one step wide is final.

Bisection assumes that a contract that breaks at x also breaks above x (one edge). That is checked, not
assumed silently: every value evaluated below a reported edge must hold and every value above it must
fail; otherwise the result says ``monotone = false`` and lists the values that disagree.

A run that ends in an error (an exception, not a violated contract) stops the envelope with
:class:`EnvelopeError`: a crash is no verdict. The assumptions A1 and A2 are not bisected; their verdict at
every evaluated value is kept in ``evaluated`` (a guarantee whose assumption broke is still reported as it
was checked).
"""

from __future__ import annotations

import dataclasses
import math
import sys
import tempfile
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from hiercon_mj.errors import ConfigError, HierconError

#: Knobs the envelope can bisect over: key → (unit, default low, default high, default tol).
KNOBS: dict[str, tuple[str, float, float, float]] = {
    "knobs.asymmetry": ("", 0.0, 0.3, 0.0125),
    "knobs.command_latency": ("s", 0.0, 0.16, 0.005),
}

#: The bisected contracts, in the order reported; the assumptions recorded alongside.
CONTRACTS: tuple[str, ...] = ("P1", "P2", "P3", "spec")
ASSUMPTIONS: tuple[str, ...] = ("A1", "A2")

#: ``progress(runs_done, runs_total, text)``: runs finished, and the runs the envelope will take at most
#: (it shrinks when brackets close or share a midpoint).
EnvelopeProgress = Callable[[int, int, str], None]


class EnvelopeError(HierconError):
    """A run of the envelope failed with an error (named: value, seed, message)."""


@dataclasses.dataclass(frozen=True)
class Edge:
    """One contract's envelope: it holds on every seed up to ``holds_up_to``, and fails at ``fails_at``.

    ``holds_up_to`` is ``None`` when it fails already at ``low``; ``fails_at`` is ``None`` when it holds up
    to ``high``. The true edge lies in (holds_up_to, fails_at], at most ``tol`` (or one grid step) wide.
    """

    contract: str
    holds_up_to: float | None
    fails_at: float | None
    monotone: bool
    disagreeing: tuple[float, ...] = ()


@dataclasses.dataclass
class Envelope:
    """The envelope of one scenario and mode over one knob.

    ``first_to_fail``: the contracts with the lowest ``fails_at`` (empty when all hold to ``high``);
    ``first_failure_at``: that value. ``grid``: the knob's quantum (None: continuous). ``runs``: runs made.
    """

    scenario: str
    mode: str
    key: str
    low: float
    high: float
    tol: float
    seeds: tuple[int, ...]
    edges: dict[str, Edge]
    evaluated: dict[float, dict[str, bool]]
    grid: float | None = None
    fixed: dict[str, Any] = dataclasses.field(default_factory=dict)
    runs: int = 0

    @property
    def first_failure_at(self) -> float | None:
        fails = [e.fails_at for e in self.edges.values() if e.fails_at is not None]
        return min(fails) if fails else None

    @property
    def first_to_fail(self) -> tuple[str, ...]:
        at = self.first_failure_at
        return () if at is None else tuple(c for c, e in self.edges.items() if e.fails_at == at)

    def to_json(self) -> dict[str, Any]:
        return {**{k: v for k, v in dataclasses.asdict(self).items() if k not in ("edges", "evaluated")},
                "first_to_fail": list(self.first_to_fail), "first_failure_at": self.first_failure_at,
                "edges": {k: dataclasses.asdict(e) for k, e in self.edges.items()},
                "evaluated": {f"{x:.6g}": v for x, v in sorted(self.evaluated.items())}}


def _verdicts(row: Mapping[str, Any], mode: str) -> dict[str, bool]:
    """Which contracts (and assumptions) held in one run's row."""
    p1 = "contracts.P1.hw.holds" if mode == "hardware" and "contracts.P1.hw.holds" in row else "contracts.P1.holds"

    def group(prefix: str) -> bool:
        keys = [k for k in row if k.startswith(prefix) and k.endswith(".holds")]
        return all(row[k] is not False for k in keys)

    return {"P1": bool(row.get(p1)), "P2": bool(row.get("contracts.P2.holds")),
            "P3": bool(row.get("contracts.P3.holds")), "spec": bool(row.get("spec_satisfied")),
            "A1": group("contracts.A1."), "A2": group("contracts.A2.")}


class _Evaluator:
    """Runs (and caches) all seeds at one knob value; a value holds a contract when every seed does.

    The runs go through the sweep machinery's executor (``executor``: in this process, or a spawn pool kept
    for the whole envelope) and :func:`~hiercon_mj.experiments.sweep.executors.drain` (Ctrl-C: the running
    runs finish, then KeyboardInterrupt)."""

    def __init__(self, base: dict[str, Any], base_dir: str | None, mode: str, key: str, seeds: Sequence[int],
                 fixed: Mapping[str, Any], driver: str, workdir: Path, executor: Any,
                 on_run: Callable[[str], None] | None = None) -> None:
        self.base, self.base_dir, self.mode, self.key = base, base_dir, mode, key
        self.seeds, self.fixed, self.driver, self.workdir = tuple(seeds), dict(fixed), driver, workdir
        self.executor = executor
        self.on_run = on_run
        self.runs = 0
        self.cache: dict[float, dict[str, bool]] = {}

    def __call__(self, x: float) -> dict[str, bool]:
        x = float(x)
        if x not in self.cache:
            self.prefetch([x])
        return self.cache[x]

    def prefetch(self, xs: Sequence[float]) -> None:
        from hiercon_mj.experiments.points import run_point
        from hiercon_mj.experiments.sweep.executors import drain

        todo = list(dict.fromkeys(float(x) for x in xs if float(x) not in self.cache))
        tasks = [{"key": f"{self.mode}-{x:.6g}-{s}", "params": {self.key: x}, "seed": s, "base": self.base,
                  "fixed": {**self.fixed, "tracking.mode": self.mode}, "driver": self.driver, "figures": False,
                  "run_dir": str(self.workdir / f"{self.mode}_{x:.6g}_{s}"), "base_dir": self.base_dir}
                 for x in todo for s in self.seeds]
        if not tasks:
            return
        rows: list[dict[str, Any]] = []
        if drain(self.executor, run_point, tasks, lambda row: rows.append(self._done(row)), say=_say):
            raise KeyboardInterrupt
        for x in todo:
            mine = [_verdicts(r, self.mode) for r in rows if r["param." + self.key] == x]
            self.cache[x] = {c: all(v[c] for v in mine) for c in (*CONTRACTS, *ASSUMPTIONS)}

    def _done(self, row: dict[str, Any]) -> dict[str, Any]:
        x = row.get("param." + self.key)
        if row.get("status") == "interrupted":
            raise KeyboardInterrupt
        if row.get("status") != "ok":
            msg = str(row.get("error") or "no message").strip().splitlines()
            raise EnvelopeError(f"the {self.mode}-mode run at {self.key} = {x} (seed {row.get('seed')}) failed: "
                                f"{msg[-1] if msg else 'no message'}")
        self.runs += 1
        if self.on_run is not None:
            self.on_run(f"{self.key} = {x:.6g}, seed {row.get('seed')}")
        return row


def _say(message: str) -> None:
    """The sweep's Ctrl-C lines, in the envelope's words."""
    print(message.replace("hiercon sweep", "hiercon envelope").replace("point(s)", "run(s)")
          .replace("; they run again on resume", ""), file=sys.stderr, flush=True)


def _snap(x: float, grid: float | None) -> float:
    if grid is None:
        return float(x)
    return round(round(x / grid) * grid, 12)


def _bisect(holds: Callable[[float], bool], low: float, high: float, tol: float,
            grid: float | None = None) -> tuple[float | None, float | None]:
    """(largest x found to hold, smallest x found to fail) for one contract; see :func:`_bisect_all`."""
    out = _bisect_all(lambda x: {"c": holds(x)}, lambda xs: None, ("c",), low, high, tol, grid)
    return out["c"]


def rounds(low: float, high: float, tol: float, grid: float | None = None) -> int:
    """The bisection rounds after the two ends, at most: halvings of ``high − low`` down to ``tol`` (on a
    grid: down to ``max(tol, grid)``)."""
    width = max(tol, grid or 0.0) * (1 + 1e-9)
    return max(0, math.ceil(math.log2((high - low) / width))) if high - low > width else 0


def _bisect_all(verdicts: Callable[[float], Mapping[str, bool]], prefetch: Callable[[Sequence[float]], None],
                contracts: Sequence[str], low: float, high: float, tol: float, grid: float | None = None,
                on_round: Callable[[int, int], None] | None = None) -> dict[str, tuple[float | None, float | None]]:
    """Bisect every contract at once: each round evaluates the open brackets' distinct midpoints together
    (``prefetch``), so contracts whose edges lie close share runs. ``on_round(open_brackets, rounds_left)``
    is called before each round. Returns contract → (holds_up_to, fails_at)."""
    prefetch([low, high])
    out: dict[str, tuple[float | None, float | None]] = {}
    open_: dict[str, list[float]] = {}
    for c in contracts:
        if not verdicts(low)[c]:
            out[c] = (None, low)
        elif verdicts(high)[c]:
            out[c] = (high, None)
        else:
            open_[c] = [low, high]
    left = rounds(low, high, tol, grid)
    while open_:
        mids: dict[str, float] = {}
        for c, (lo, hi) in list(open_.items()):
            mid = _snap(0.5 * (lo + hi), grid)
            if hi - lo <= tol * (1 + 1e-9) or not lo < mid < hi:  # (a float's last bits: 0.025 − 0.02 > 0.005)
                out[c] = (lo, hi)
                del open_[c]
            else:
                mids[c] = mid
        if not mids:
            break
        if on_round is not None:
            on_round(len(set(mids.values())), left)
        prefetch(list(mids.values()))
        left = max(0, left - 1)
        for c, mid in mids.items():
            if verdicts(mid)[c]:
                open_[c][0] = mid
            else:
                open_[c][1] = mid
    return out


def knob_grid(exp: Any, key: str) -> float | None:
    """The quantum of ``key`` in ``exp``'s simulator: the physics step for the command latency, else None."""
    if key == "knobs.command_latency":
        return float(exp.sim.timestep)
    return None


def contract_envelope(experiment_file: str | Path, *, mode: str, key: str = "knobs.asymmetry",
                      low: float | None = None, high: float | None = None, tol: float | None = None,
                      seeds: Sequence[int] = (0, 1), fixed: Mapping[str, Any] | None = None,
                      driver: str = "mujoco", workers: int = 1, progress: Callable[[str], None] | None = None,
                      run_progress: EnvelopeProgress | None = None) -> Envelope:
    """The envelope of ``experiment_file`` in tracking ``mode`` over ``key`` (see the module docstring).

    ``low``/``high``/``tol`` default per knob (:data:`KNOBS`); ``fixed`` adds dotted overrides to every run
    (default ``run.laps = 1``; ``sim.preset`` picks the robot). ``progress(line)`` gets one line per
    contract at the end; ``run_progress(done, total, text)`` follows the runs (see :data:`EnvelopeProgress`).

    Raises:
        ConfigError: an unknown mode or key, or a bad interval (named). EnvelopeError: a run failed.
    """
    from hiercon_mj.experiments.config import load_experiment
    from hiercon_mj.experiments.sweep.executors import open_executor

    if mode not in ("thesis", "hardware"):
        raise ConfigError(f"envelope mode must be 'thesis' or 'hardware', got {mode!r}")
    if key not in KNOBS:
        raise ConfigError(f"envelope key {key!r} is not one of {', '.join(KNOBS)}")
    _, d_low, d_high, d_tol = KNOBS[key]
    low = d_low if low is None else float(low)
    high = d_high if high is None else float(high)
    tol = d_tol if tol is None else float(tol)
    if not (0.0 <= low < high) or not tol > 0:
        raise ConfigError(f"envelope interval needs 0 <= low < high and tol > 0, got low={low!r}, high={high!r}, "
                          f"tol={tol!r}")
    if key == "knobs.asymmetry" and high >= 1.0:
        raise ConfigError(f"envelope over knobs.asymmetry needs high < 1 (a stopped wheel), got {high!r}")
    if not seeds:
        raise ConfigError("envelope needs at least one seed")
    if not (isinstance(workers, int) and workers >= 1):
        raise ConfigError(f"envelope `workers` must be an integer >= 1, got {workers!r}")
    path = Path(experiment_file)
    exp = load_experiment(path)
    grid = knob_grid(exp, key)
    low, high = _snap(low, grid), _snap(high, grid)
    fixed = dict(fixed or {"run.laps": 1})
    n_seeds = len(seeds)
    state = {"total": (2 + len(CONTRACTS) * rounds(low, high, tol, grid)) * n_seeds}

    with tempfile.TemporaryDirectory(prefix="hiercon-envelope-") as tmp:
        ev: _Evaluator

        def on_run(text: str) -> None:
            if run_progress is not None:
                run_progress(ev.runs, max(state["total"], ev.runs), text)

        def on_round(n_mids: int, left: int) -> None:
            # at most this round's midpoints in each round left (brackets only close or merge)
            state["total"] = ev.runs + n_mids * left * n_seeds

        if run_progress is not None:
            run_progress(0, state["total"], f"{exp.name} {mode} mode")
        with open_executor(workers if workers > 1 else 0, None, 2) as executor:
            ev = _Evaluator(exp.to_dict(), str(path.parent), mode, key, seeds, fixed, driver, Path(tmp), executor,
                            on_run=on_run)
            found = _bisect_all(ev, ev.prefetch, CONTRACTS, low, high, tol, grid, on_round=on_round)
        edges = {}
        for c in CONTRACTS:
            up, fail = found[c]
            if progress:
                progress(f"{exp.name} {mode} {c}: holds up to {up}, fails at {fail}")
            bad = tuple(sorted(x for x, v in ev.cache.items()
                               if (up is not None and x <= up and not v[c]) or (fail is not None and x >= fail
                                                                                and v[c])))
            edges[c] = Edge(c, up, fail, not bad, bad)
        if run_progress is not None:
            run_progress(ev.runs, ev.runs, "done")
        return Envelope(exp.name, mode, key, low, high, tol, tuple(seeds), edges, dict(ev.cache), grid, fixed,
                        ev.runs)
