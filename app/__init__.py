"""Hierarchical QP collision avoidance for two surgical manipulators.

The package is laid out by responsibility:

- :mod:`app.model`     pinocchio arm+tool models, coal collision geometry, kinematic state;
- :mod:`app.tasks`     task residuals and Jacobians (RCM, pose, collision, manipulability);
- :mod:`app.limits`    joint limits and the velocity damper (inequalities);
- :mod:`app.hqp`       the prioritised cascade of proxsuite QPs (numba kernels);
- :mod:`app.assembly`  every level's rows in one compiled call;
- :mod:`app.controller` the two-arm hierarchy wired from tasks and limits;
- :mod:`app.scenario`  TOML scenario files, trajectories and obstacle motion;
- :mod:`app.sim`       headless runs, metrics, plots and the report;
- :mod:`app.web`       the viser teleoperation front end (the only UI code).
"""

import hashlib as _hashlib
import os as _os
import tempfile as _tempfile
from pathlib import Path as _Path

# The controller works on matrices of at most ~30 x 30: multi-threaded BLAS only
# adds wake-up latency and steals the second core from the control loop.  Set
# before numpy is first imported (``python -m app`` imports this package first);
# an explicit environment setting wins.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")



def _numba_cache_dir() -> str:
    """A numba cache directory keyed by a hash of this package's sources.

    numba's own cache only checks the file that defines a kernel: a kernel that
    calls kernels from other modules (``app.assembly``) would keep running stale
    machine code after those change.  Keying the whole cache by the sources
    makes any edit recompile everything once (a few seconds) instead.
    """
    digest = _hashlib.sha1()
    for path in sorted(_Path(__file__).parent.rglob("*.py")):
        digest.update(path.read_bytes())
    base = _os.environ.get("XDG_CACHE_HOME") or _os.path.join(_os.path.expanduser("~"), ".cache")
    if not _os.access(_os.path.dirname(base) or ".", _os.W_OK) and not _os.access(base, _os.W_OK):
        base = _tempfile.gettempdir()
    return _os.path.join(base, "hqp-surgery", "numba", digest.hexdigest()[:16])


_os.environ.setdefault("NUMBA_CACHE_DIR", _numba_cache_dir())

__version__ = "0.1.0"
