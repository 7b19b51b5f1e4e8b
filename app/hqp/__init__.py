"""Hierarchical QP (Kanoun-style cascade with null-space projection): level QPs by DAQP,
then a primal active-set method (proxsuite only with ``backend="proxsuite"``; see
docs/design.md).

Modules: :mod:`~app.hqp.solver` (the cascade's driver), :mod:`~app.hqp.level_chain`
(a level's QP solvers, tried in turn), :mod:`~app.hqp.levels` (the levels' records
and reports), :mod:`~app.hqp.kernels` (the compiled cascade: runs of levels, kept
bounds), :mod:`~app.hqp.projector` (the null-space projector's update),
:mod:`~app.hqp.dense` (compiled checks and small solves), :mod:`~app.hqp.active_set`
(the compiled primal active-set fallback), :mod:`~app.hqp.qp_solvers` (DAQP and the
active set as a level calls them), :mod:`~app.hqp.gc_clock` (the collector's pauses,
left out of the time budget)."""

from app.hqp.levels import HqpResult, LevelProblem, LevelReport, LevelSpec, StackedRows
from app.hqp.solver import HierarchicalQP

__all__ = ["HierarchicalQP", "HqpResult", "LevelProblem", "LevelReport", "LevelSpec",
           "StackedRows"]
