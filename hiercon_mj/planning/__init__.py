"""Top layer: workspaces, the transition system S3, team products and optimal accepting runs.

Public API::

    Workspace(cells, *, region=None, holes=()), Cell, make_cell, grid_workspace(..., obstacles=()),
        workspace_from_config(WorkspaceConfig)
    build_s3(workspace, *, transition_filter=None, corners=False) -> nx.DiGraph  (shared edges)
    TeamSystem (robot-indexed propositions: b_i = robot i in a b cell; b = some robot in a b cell)
    Planner(workspace, robot_names, spec, *, config, engine="auto", generalized=True, ...) with
        .plan(start_cells, automaton_states=None), .valuation(team_cells), .automaton (BuchiAutomaton:
        .step(states, valuation); Spot's generalized Büchi automaton for the lasso objective when it has
        several acceptance marks, else state-based)
    Planner.from_config(workspace | WorkspaceConfig, SpecConfig, PlanningConfig, robot_names, *,
        transition_filter=None, base_dir=None)
    (an experiment's planner, with the N-step reachability filter from sets: hiercon_mj.runtime.setup.planner_for)
    Plan (.robots[name].prefix/.suffix, .team_prefix/.team_suffix, .automaton_prefix/.automaton_suffix,
        .word.prefix/.word.cycle, .cost, .formula, .stats), RobotPlan, Word
"""

from hiercon_mj.planning.plan import Plan, RobotPlan, Word
from hiercon_mj.planning.planner import Planner
from hiercon_mj.planning.s3 import TransitionFilter, build_s3
from hiercon_mj.planning.team import TeamSystem, robot_ap
from hiercon_mj.planning.workspace import Cell, Workspace, grid_workspace, make_cell, workspace_from_config

__all__ = [
    "Cell",
    "Plan",
    "Planner",
    "RobotPlan",
    "TeamSystem",
    "TransitionFilter",
    "Word",
    "Workspace",
    "build_s3",
    "grid_workspace",
    "make_cell",
    "robot_ap",
    "workspace_from_config",
]
