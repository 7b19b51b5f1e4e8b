"""Hierarchical QP (Kanoun-style cascade with null-space projection): level QPs by DAQP,
then a primal active-set method (proxsuite only with ``backend="proxsuite"``; see
docs/design.md)."""

from app.hqp.solver import (
    HierarchicalQP,
    HqpResult,
    LevelProblem,
    LevelReport,
    LevelSpec,
    StackedRows,
)

__all__ = ["HierarchicalQP", "HqpResult", "LevelProblem", "LevelReport", "LevelSpec",
           "StackedRows"]
