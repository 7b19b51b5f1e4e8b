"""The cascade's records: a level's spec and rows, the stacked rows of a cycle, and
what a cascade reports (its joint velocity and each level's outcome)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import overload

import numpy as np

from app.hqp import kernels
from app.tasks.base import InequalityRows, TaskRows


@dataclass(frozen=True)
class LevelSpec:
    """Fixed shape and weights of one priority level.

    Attributes:
        name: label used in reports and errors.
        n_objective: number of least-squares rows.
        n_inequality: number of own inequality rows (each gets a slack variable).
        damping: ``K_d``, regularisation of the level's joint-velocity step.
        slack_weight: ``K_w``, weight of the slack norm.
        scaled: when the level's unconstrained minimiser leaves the feasible set (the
            box, the kept rows), take the largest fraction of that step that stays in
            it instead of solving the level's QP (for a regularising lowest level,
            not a task; ignored while the level has active inequality rows).  The
            fraction is an improvement all the same (the objective is convex and
            ``z = 0`` is feasible) and never moves a higher level.
    """

    name: str
    n_objective: int
    n_inequality: int = 0
    damping: float = 1e-6
    slack_weight: float = 1.0
    scaled: bool = False


@dataclass
class LevelProblem:
    """Data of one level for one cycle (shapes as in its :class:`LevelSpec`)."""

    objective: TaskRows
    inequality: InequalityRows | None = None


@dataclass(frozen=True)
class StackedRows:
    """Every level's rows in one set of arrays, levels in priority order: what the
    :class:`LevelProblem` rows of a :class:`~app.control.hierarchy.Hierarchy` are views of.

    Attributes:
        J, target, weight: objective rows of all levels stacked ((M, n), (M,), (M,)).
        C, d: inequality rows of all levels stacked ((K, n), (K,)).
    """

    J: np.ndarray
    target: np.ndarray
    weight: np.ndarray
    C: np.ndarray
    d: np.ndarray


@dataclass
class LevelReport:
    """Outcome of one level: the QP solver's status, iterations, solve time [us]."""

    name: str
    status: str
    iterations: int
    solve_time_us: float
    skipped: bool = False
    qp: bool = True
    """False when the unconstrained minimiser was feasible (no QP solver call)."""


@dataclass
class HqpResult:
    """Joint velocity [rad/s] and per-level reports of one cascade."""

    dq: np.ndarray
    levels: Sequence[LevelReport] = field(default_factory=list)
    failure: str = ""
    """Why the cascade stopped early (a level below the hard ones failed or the time
    budget ran out): ``dq`` is then the solution of the levels above it."""


class LevelReports(Sequence[LevelReport]):
    """The per-level reports of one cascade, made when first read.

    Most cycles nobody reads them (the live loop reads a step's reports only to
    describe its slowest one): a cascade records the compiled runs (first and
    stop level, time) and the reports of its QP levels, and keeps a copy of the
    levels' status codes; reading builds the :class:`LevelReport` list.  The time
    of a compiled run is shared equally by the levels it covered, those DAQP solved
    inside it (:func:`app.hqp.kernels.qp_levels`) among them.
    """

    __slots__ = ("_names", "_status", "_iterations", "_alpha", "_parts", "_list")

    def __init__(self, names: tuple[str, ...], status: np.ndarray, iterations: np.ndarray,
                 alpha: np.ndarray) -> None:
        self._names = names
        self._status = status
        self._iterations = iterations
        self._alpha = alpha
        self._parts: list[tuple[int, int, float] | LevelReport] = []
        self._list: list[LevelReport] | None = None

    def add_run(self, p0: int, stop: int, elapsed_s: float) -> None:
        """Levels ``p0 .. stop - 1`` ran compiled in ``elapsed_s`` [s]."""
        self._parts.append((p0, min(stop, len(self._names)), elapsed_s))

    def add(self, report: LevelReport) -> None:
        """A level solved (or failed) by the QP chain."""
        self._parts.append(report)

    def done(self) -> LevelReports:
        """Keep the status codes (and the compiled QP levels' iterations and step
        fractions) as they are now (the solver reuses its arrays)."""
        self._status = self._status.copy()
        # ``in`` on the list: numpy's ``(a == v).any()`` costs ~4 us on five levels.
        if kernels.STATUS_DAQP in self._status.tolist():
            self._iterations = self._iterations.copy()
            self._alpha = self._alpha.copy()
        return self

    def _build(self) -> list[LevelReport]:
        out: list[LevelReport] = []
        for part in self._parts:
            if isinstance(part, LevelReport):
                out.append(part)
                continue
            p0, stop, elapsed_s = part
            share_us = elapsed_s * 1e6 / max(stop - p0, 1)
            for k in range(p0, stop):
                code = self._status[k]
                if code == kernels.STATUS_SKIPPED:
                    out.append(LevelReport(self._names[k], "skipped", 0, share_us,
                                           skipped=True, qp=False))
                elif code == kernels.STATUS_DAQP:
                    alpha = float(self._alpha[k])
                    status = ("DAQP_SOLVED" if alpha >= 1.0
                              else f"DAQP_SOLVED->SCALED({alpha:.3g})")
                    out.append(LevelReport(self._names[k], status, int(self._iterations[k]),
                                           share_us))
                elif code == kernels.STATUS_SCALED:
                    out.append(LevelReport(self._names[k], "UNCONSTRAINED->SCALED", 0,
                                           share_us, qp=False))
                else:
                    out.append(LevelReport(self._names[k], "UNCONSTRAINED", 0, share_us,
                                           qp=False))
        return out

    @property
    def reports(self) -> list[LevelReport]:
        """The reports as a list (built once)."""
        if self._list is None:
            self._list = self._build()
        return self._list

    @overload
    def __getitem__(self, i: int) -> LevelReport: ...

    @overload
    def __getitem__(self, i: slice) -> list[LevelReport]: ...

    def __getitem__(self, i: int | slice) -> LevelReport | list[LevelReport]:
        return self.reports[i]

    def __len__(self) -> int:
        return len(self.reports)

    def __eq__(self, other: object) -> bool:
        if isinstance(other, LevelReports):
            return self.reports == other.reports
        return isinstance(other, list) and self.reports == other

    def __repr__(self) -> str:
        return repr(self.reports)
