"""Hierarchical QP (Kanoun-style cascade with null-space projection) on proxsuite."""

from app.hqp.solver import HierarchicalQP, HqpResult, LevelProblem, LevelReport, LevelSpec

__all__ = ["HierarchicalQP", "HqpResult", "LevelProblem", "LevelReport", "LevelSpec"]
