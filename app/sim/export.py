"""Per-cycle export of a run: one row per step, units in the column names.

Columns: ``t_s``; per arm ``<arm>.q<j>_rad`` (every joint, scenario order),
``<arm>.tip_x_m`` ... ``tip_z_m``, ``<arm>.tip_qw`` ... ``tip_qz`` (unit quaternion),
``<arm>.target_x_m`` ... ``target_z_m``, ``<arm>.ee_pos_error_m``,
``<arm>.ee_rot_error_rad``, ``<arm>.rcm_error_m``, ``<arm>.min_distance_m`` (empty when
the arm has no pair), ``<arm>.beta``, ``<arm>.manipulability``; per obstacle
``<name>.x_m`` ... ``z_m``; ``cycle_ms``, ``ok``.  A ``.parquet`` file needs pyarrow
(the ``parquet`` extra); ``.csv`` needs nothing.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from app.errors import ScenarioError
from app.sim.runner import RunLog

SUFFIXES = (".csv", ".parquet")


def check_export_path(path: Path) -> None:
    """Refuse an export file whose suffix is neither ``.csv`` nor ``.parquet``, or a
    ``.parquet`` without pyarrow (one line, before the run starts).

    Raises:
        ScenarioError: the reason.
    """
    if path.suffix not in SUFFIXES:
        raise ScenarioError(f"--export {path}: the file must end in .csv or .parquet")
    if path.suffix == ".parquet":
        try:
            import pyarrow  # noqa: F401
        except ImportError:
            raise ScenarioError(f"--export {path}: Parquet needs pyarrow "
                                f"(pip install -e '.[parquet]'); .csv needs nothing") from None


def export_columns(log: RunLog) -> dict[str, np.ndarray]:
    """The export's columns in order (see the module docstring)."""
    cols: dict[str, np.ndarray] = {"t_s": np.asarray(log.t_s, float)}
    for i, name in enumerate(log.arm_names):
        if log.q_rad:
            for j in range(log.q_rad[i].shape[1]):
                cols[f"{name}.q{j}_rad"] = log.q_rad[i][:, j]
        for a, axis in enumerate("xyz"):
            cols[f"{name}.tip_{axis}_m"] = log.tip_m[:, i, a]
        if log.tip_wxyz is not None:
            for a, c in enumerate("wxyz"):
                cols[f"{name}.tip_q{c}"] = log.tip_wxyz[:, i, a]
        for a, axis in enumerate("xyz"):
            cols[f"{name}.target_{axis}_m"] = log.tip_desired_m[:, i, a]
        cols[f"{name}.ee_pos_error_m"] = log.ee_pos_error_m[:, i]
        cols[f"{name}.ee_rot_error_rad"] = log.ee_rot_error_rad[:, i]
        cols[f"{name}.rcm_error_m"] = log.rcm_error_m[:, i]
        md = log.min_distance_m[:, i].astype(float)
        cols[f"{name}.min_distance_m"] = np.where(np.isfinite(md), md, np.nan)
        cols[f"{name}.beta"] = log.beta[:, i]
        cols[f"{name}.manipulability"] = log.manipulability[:, i]
    for o, ob in enumerate(log.scenario.obstacles):
        if o < log.obstacle_m.shape[1]:
            for a, axis in enumerate("xyz"):
                cols[f"{ob.name}.{axis}_m"] = log.obstacle_m[:, o, a]
    cols["cycle_ms"] = np.asarray(log.cycle_ms, float)
    cols["ok"] = np.asarray(log.ok, bool)
    return cols


def export_log(log: RunLog, path: Path) -> Path:
    """Write the per-step table of ``log`` to ``path`` (``.csv`` or ``.parquet``)."""
    check_export_path(path)
    cols = export_columns(log)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix == ".parquet":
        import pyarrow as pa
        import pyarrow.parquet as pq

        pq.write_table(pa.table({k: pa.array(v) for k, v in cols.items()}), path)
        return path
    names = list(cols)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(names)
        data = [cols[n] for n in names]
        for j in range(len(cols["t_s"])):
            w.writerow(["" if (isinstance(v, float) and v != v) else
                        (int(v) if isinstance(v, bool | np.bool_) else repr(float(v)))
                        for v in (c[j] for c in data)])
    return path
