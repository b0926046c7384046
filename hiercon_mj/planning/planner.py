"""The top-layer planner: formula (or HOA automaton) + workspace + team → optimal accepting run.

A :class:`Planner` is built once per experiment (automaton, team system, transition tables) and can plan
again from any team configuration and automaton states, which is what the runtime needs to replan.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

import networkx as nx

from hiercon_mj.errors import PlanningError, SpecError
from hiercon_mj.planning.config import PlanningConfig
from hiercon_mj.planning.plan import Plan, RobotPlan, Word
from hiercon_mj.planning.s3 import TransitionFilter, build_s3
from hiercon_mj.planning.search import (
    DENSE_LIMIT,
    LassoSolution,
    NoLasso,
    ProductProblem,
    solve_dense,
    solve_explicit,
    solve_tensor,
)
from hiercon_mj.planning.team import TeamSystem
from hiercon_mj.planning.workspace import Workspace, workspace_from_config
from hiercon_mj.spec.automaton import BuchiAutomaton, load_hoa, translate
from hiercon_mj.spec.formula import format_formula, parse_formula


class Planner:
    """Plans optimal accepting lassos for one team, one workspace and one specification.

    Args:
        workspace: the cell partition.
        robot_names: the team, in proposition-index order (``b_1`` is the first robot).
        spec: formula text (Spot syntax), a parsed ``spot.formula``, or a :class:`BuchiAutomaton`.
        config: lasso options (beta, cost, collisions, swaps).
        deterministic: ask Spot for a deterministic automaton (formula input only).
        s3: a prebuilt S3 graph (skips :func:`build_s3`); ``transition_filter`` is then ignored.
        transition_filter: ``(ci, cj) -> keep?`` applied when building S3.
        engine: ``"auto"`` (dense for small products, else tensor for unit moves, explicit for metres),
            ``"dense"``, ``"explicit"`` or ``"tensor"`` (unit moves only); all compute the same optimum.

    Raises:
        SpecError: a syntax error, or a proposition that no cell (or robot index) can make true.
        PlanningError: more robots than cells with collisions forbidden.
    """

    def __init__(
        self,
        workspace: Workspace,
        robot_names: Sequence[str],
        spec: object,
        *,
        config: PlanningConfig | None = None,
        deterministic: bool = False,
        s3: nx.DiGraph | None = None,
        transition_filter: TransitionFilter | None = None,
        engine: str = "auto",
    ) -> None:
        if engine not in ("auto", "dense", "explicit", "tensor"):
            raise ValueError(f"`engine` must be 'auto', 'dense', 'explicit' or 'tensor', got {engine!r}")
        if not robot_names:
            raise PlanningError("a plan needs at least one robot")
        self.workspace = workspace
        self.robot_names: tuple[str, ...] = tuple(robot_names)
        config = config if config is not None else PlanningConfig()
        self.config = config
        self.engine = engine
        self.transition_filter = transition_filter
        self.s3 = s3 if s3 is not None else build_s3(workspace, transition_filter=transition_filter)
        if isinstance(spec, BuchiAutomaton):
            self.automaton = spec
            self.formula_text = format_formula(spec.formula) if spec.formula is not None else ""
        else:
            f = parse_formula(spec) if isinstance(spec, str) else spec
            self.formula_text = format_formula(f)
            self.automaton = translate(f, deterministic=deterministic)
        self.team = TeamSystem(
            self.s3,
            len(self.robot_names),
            forbid_collisions=config.forbid_collisions,
            forbid_swaps=config.forbid_swaps,
        )
        self.team.check_propositions(self.automaton.aps, formula=self.formula_text)
        table = self.automaton.transition_table(self.team.valuations)
        self.problem = ProductProblem(
            self.team, table, self.automaton.accepting_states, beta=config.beta, cost=config.cost
        )

    # -- queries ---------------------------------------------------------------------------------------
    def valuation(self, team_cells: Sequence[str]) -> frozenset[str]:
        """Propositions true when robot ``i`` is in ``team_cells[i]``: ``{b_1, b, ...}``."""
        return self.team.valuation(team_cells)

    def initial_automaton_states(self, start_cells: Sequence[str]) -> set[int]:
        """Automaton states after reading the start configuration from the automaton's initial state."""
        return self.automaton.step({self.automaton.initial}, self.valuation(start_cells))

    def start_cells_at(self, positions: Iterable[Sequence[float]]) -> tuple[str, ...]:
        """The cell of each robot position [m]; PlanningError names a position outside every cell."""
        out = []
        for name, p in zip(self.robot_names, positions, strict=True):
            c = self.workspace.cell_at(p)
            if c is None:
                raise PlanningError(f"robot {name!r} starts at {tuple(p)!r}, outside every cell")
            out.append(c)
        return tuple(out)

    def _solver(self) -> Callable[[ProductProblem, list[int]], LassoSolution | NoLasso]:
        """auto: dense (small products), else tensor (unit moves) or explicit (metres)."""
        if self.engine == "auto":
            if int(self.team.valid.sum()) * self.problem.Q <= DENSE_LIMIT:
                return solve_dense
            tensor_ok = self.config.cost == "moves" and (self.team.forbid_collisions or not self.team.forbid_swaps)
            return solve_tensor if tensor_ok else solve_explicit
        return {"dense": solve_dense, "tensor": solve_tensor, "explicit": solve_explicit}[self.engine]

    # -- planning --------------------------------------------------------------------------------------
    def plan(self, start_cells: Sequence[str], automaton_states: set[int] | None = None) -> Plan:
        """The optimal accepting run from ``start_cells`` (one cell name per robot).

        Args:
            start_cells: the team's current cells, robot order.
            automaton_states: automaton states *after* reading the start configuration (the states the
                history so far, current configuration included, is consistent with); default: the
                successors of the initial state on the start valuation.

        Raises:
            PlanningError: the formula is unsatisfiable (empty automaton), the start configuration is not
                allowed, or the workspace cannot satisfy the formula from these cells (no reachable
                accepting cycle); the message names the formula and the start cells.
        """
        t_start = time.perf_counter()
        start = tuple(start_cells)
        what = f"formula {self.formula_text!r}" if self.formula_text else "the given automaton"
        if self.automaton.is_empty():
            raise PlanningError(f"{what} is unsatisfiable: its Büchi automaton accepts no word")
        t0 = self.team.encode(start)
        if not self.team.valid[t0]:
            raise PlanningError(f"start cells {list(start)} put two robots in one cell (collisions are forbidden)")
        if automaton_states is None:
            states = self.initial_automaton_states(start)
        else:
            states = {int(q) for q in automaton_states}
            bad = [q for q in states if not 0 <= q < self.automaton.num_states]
            if bad:
                raise PlanningError(f"automaton state {bad[0]} does not exist (0..{self.automaton.num_states - 1})")
        if not states:
            raise PlanningError(
                f"the workspace cannot satisfy {what} from start cells {list(start)}: the start valuation "
                f"{sorted(self.valuation(start))} already violates it (no automaton state left)"
            )
        init = self.problem.initial_states(t0, states)
        sol = self._solver()(self.problem, init)
        if not isinstance(sol, LassoSolution):
            why = (
                "no accepting product state is reachable"
                if sol.reachable_accepting == 0
                else f"{sol.reachable_accepting} accepting product states are reachable but none lies on a cycle"
            )
            raise PlanningError(
                f"the workspace cannot satisfy {what} from start cells {list(start)}: no reachable accepting "
                f"cycle ({why}; {sol.product_states} product states explored)"
            )
        elapsed = (time.perf_counter() - t_start) * 1e3
        return self._to_plan(sol, elapsed)

    def _to_plan(self, sol: LassoSolution, elapsed_ms: float) -> Plan:
        team = self.team
        tp = [team.names_of(t) for t, _ in sol.prefix]
        ts = [team.names_of(t) for t, _ in sol.cycle]
        robots = {
            name: RobotPlan(name, [c[i] for c in tp], [c[i] for c in ts]) for i, name in enumerate(self.robot_names)
        }
        word = Word([team.valuations[team.valuation_ids[t]] for t, _ in sol.prefix],
                    [team.valuations[team.valuation_ids[t]] for t, _ in sol.cycle])
        return Plan(
            robots=robots,
            team_prefix=tp,
            team_suffix=ts,
            automaton_prefix=[int(q) for _, q in sol.prefix],
            automaton_suffix=[int(q) for _, q in sol.cycle],
            word=word,
            cost=sol.cost,
            prefix_cost=sol.prefix_cost,
            suffix_cost=sol.cycle_cost,
            beta=self.config.beta,
            cost_kind=self.config.cost,
            formula=self.formula_text,
            stats={
                "automaton_states": self.automaton.num_states,
                "product_states": sol.product_states,
                "product_edges": sol.product_edges,
                "candidates_checked": sol.candidates_checked,
                "engine": sol.engine,
                "time_ms": elapsed_ms,
            },
        )

    @classmethod
    def from_experiment(
        cls, exp: object, *, transition_filter: TransitionFilter | None = None, base_dir: str | Path | None = None
    ) -> Planner:
        """A planner for an :class:`~hiercon_mj.experiment.Experiment`.

        When ``transition_filter`` is None and ``exp.planning.check_transitions`` is true, the filter is
        :func:`hiercon_mj.sets.transition_filter_for` ``(workspace, exp.mpc)``; a failure there is raised,
        never skipped. ``base_dir`` resolves a relative ``spec.hoa_file``.
        """
        workspace = workspace_from_config(exp.workspace)  # type: ignore[attr-defined]
        if transition_filter is None and exp.planning.check_transitions:  # type: ignore[attr-defined]
            from hiercon_mj.sets import transition_filter_for

            transition_filter = transition_filter_for(workspace, exp.mpc)  # type: ignore[attr-defined]
        spec_cfg = exp.spec  # type: ignore[attr-defined]
        if (spec_cfg.formula is None) == (spec_cfg.hoa_file is None):
            raise SpecError("`spec` needs exactly one of `formula` and `hoa_file`")
        if spec_cfg.formula is not None:
            spec: object = spec_cfg.formula
        else:
            path = Path(spec_cfg.hoa_file)
            if not path.is_absolute() and base_dir is not None:
                path = Path(base_dir) / path
            spec = load_hoa(path)
        planner = cls(
            workspace,
            [r.name for r in exp.robots],  # type: ignore[attr-defined]
            spec,
            config=exp.planning,  # type: ignore[attr-defined]
            deterministic=spec_cfg.deterministic,
            transition_filter=transition_filter,
        )
        return planner

    def experiment_start(self, exp: object) -> tuple[str, ...]:
        """The start cells of an experiment's robots (from their start positions)."""
        return self.start_cells_at([r.start for r in exp.robots])  # type: ignore[attr-defined]


def plan_experiment(exp: object, *, transition_filter: TransitionFilter | None = None) -> Plan:
    """The optimal plan of an experiment from its robots' start positions (see :meth:`Planner.from_experiment`)."""
    planner = Planner.from_experiment(exp, transition_filter=transition_filter)
    return planner.plan(planner.experiment_start(exp))
