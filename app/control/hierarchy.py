"""The hierarchy as data: a list of levels, each a list of tasks and limits.

A :class:`Level` names its tasks (objectives, :class:`app.tasks.base.Task`) and
limits (inequalities, :class:`app.tasks.base.Limit`); :class:`Hierarchy` asks
each for its row count on the given :class:`~app.control.configuration.Configuration`,
derives every level's QP sizes from them (they are never written by hand),
allocates the level matrices once, and each cycle lets every task fill its own
rows (:meth:`Hierarchy.assemble`).  Building the rows is separate from solving
them (:class:`app.hqp.HierarchicalQP`), so a test can inspect the matrices.

Adding a task is one module with a :class:`~app.tasks.base.Task` subclass and one
entry in the level list (:func:`app.control.default_hierarchy.default_levels`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from app.hqp import LevelProblem, LevelSpec, StackedRows
from app.tasks.base import INACTIVE_BOUND, InequalityRows, Limit, Task, TaskRows

if TYPE_CHECKING:
    from app.control.configuration import Configuration
    from app.control.settings import Settings


@dataclass
class Level:
    """One priority level.

    Attributes:
        name: label in reports and errors.
        tasks: objectives, their rows stacked in this order.
        limits: inequalities relaxed with slack in this level (kept, with their
            optimal slack, by every level below).
        damping: regularisation ``K_d`` of the level's joint-velocity step.
        slack_weight: weight of the slack norm.
        scaled: a step that leaves the box is scaled into it instead of solved by a
            QP (:attr:`app.hqp.LevelSpec.scaled`).
    """

    name: str
    tasks: list[Task] = field(default_factory=list)
    limits: list[Limit] = field(default_factory=list)
    damping: float = 1e-6
    slack_weight: float = 1.0
    scaled: bool = False


@dataclass
class _TaskRows:
    """Where one task's rows sit in its level's matrices: ``J``, ``b``, ``w`` views."""

    item: Task
    rows: slice
    views: tuple[np.ndarray, np.ndarray, np.ndarray]


@dataclass
class _LimitRows:
    """Where one limit's rows sit in its level's matrices: ``C``, ``d`` views."""

    item: Limit
    rows: slice
    views: tuple[np.ndarray, np.ndarray]


class Hierarchy:
    """The levels' row buffers and QP sizes for a fixed configuration.

    Args:
        levels: from the highest priority to the lowest.
        cfg: the configuration whose arms and pairs fix every row count.
    """

    def __init__(self, levels: list[Level], cfg: Configuration) -> None:
        self.levels = levels
        n = cfg.n
        self.specs: list[LevelSpec] = []
        self.problems: list[LevelProblem] = []
        self._fills: list[_TaskRows] = []
        self._limit_fills: list[_LimitRows] = []
        self.slices: dict[str, slice] = {}
        """Rows of each task and limit in its level, by name."""
        rows_of = [[t.n_rows(cfg) for t in level.tasks] for level in levels]
        limit_rows_of = [[lim.n_rows(cfg) for lim in level.limits] for level in levels]
        n_obj = sum(sum(m) for m in rows_of)
        n_ineq = sum(sum(mi) for mi in limit_rows_of)
        self.stacked = StackedRows(np.zeros((n_obj, n)), np.zeros(n_obj), np.zeros(n_obj),
                                   np.zeros((n_ineq, n)), np.full(n_ineq, INACTIVE_BOUND))
        """Every level's rows in one set of arrays; each level's are views of them."""
        st = self.stacked
        a0 = i0 = 0
        for level, m, mi in zip(levels, rows_of, limit_rows_of, strict=True):
            a1, i1 = a0 + sum(m), i0 + sum(mi)
            J, b, w = st.J[a0:a1], st.target[a0:a1], st.weight[a0:a1]
            C, d = st.C[i0:i1], st.d[i0:i1]
            a0, i0 = a1, i1
            r = 0
            for task, rows in zip(level.tasks, m, strict=True):
                s = slice(r, r + rows)
                self._fills.append(_TaskRows(task, s, (J[s], b[s], w[s])))
                self.slices[task.name] = s
                r += rows
            r = 0
            for lim, rows in zip(level.limits, mi, strict=True):
                s = slice(r, r + rows)
                self._limit_fills.append(_LimitRows(lim, s, (C[s], d[s])))
                self.slices[lim.name] = s
                r += rows
            self.specs.append(LevelSpec(level.name, sum(m), sum(mi), damping=level.damping,
                                        slack_weight=level.slack_weight,
                                        scaled=level.scaled))
            self.problems.append(LevelProblem(TaskRows(J, b, w),
                                              InequalityRows(C, d) if sum(mi) else None))

    @property
    def names(self) -> list[str]:
        return [lv.name for lv in self.levels]

    def fills(self) -> list[tuple[Task | Limit, tuple[np.ndarray, ...], bool]]:
        """Every task and limit with its row views and whether it is a limit, in the
        order :meth:`assemble` fills them."""
        out: list[tuple[Task | Limit, tuple[np.ndarray, ...], bool]] = [
            (f.item, f.views, False) for f in self._fills]
        return out + [(g.item, g.views, True) for g in self._limit_fills]

    def tasks(self) -> list[Task | Limit]:
        """Every task and limit, level by level."""
        return [f.item for f in self._fills] + [f.item for f in self._limit_fills]

    def assemble(self, cfg: Configuration, settings: Settings) -> list[LevelProblem]:
        """Every task's and limit's rows for this cycle (the configuration must be current)."""
        for f in self._fills:
            f.item.fill(cfg, settings, *f.views)
        for g in self._limit_fills:
            g.item.fill(cfg, settings, *g.views)
        return self.problems

    def rows_of(self, name: str) -> tuple[np.ndarray, ...]:
        """The current rows (views) of the task or limit called ``name``."""
        for f in self._fills:
            if f.item.name == name:
                return f.views
        for g in self._limit_fills:
            if g.item.name == name:
                return g.views
        raise KeyError(name)
