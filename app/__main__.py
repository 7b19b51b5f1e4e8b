"""``python -m app``: see :mod:`app.cli`.

A Ctrl-C while the package imports (pinocchio, coal, viser: a second or more on a
loaded machine) ends the process as SIGTERM does, at once and without a traceback:
Python's own handler would raise ``KeyboardInterrupt`` inside some module's import,
and a library that catches it there (trimesh wraps failed optional imports) is left
half imported.  :func:`app.cli.main` puts Python's handler back for the commands; the
server installs its own (:mod:`app.web.stop_signals`).
"""

import signal

signal.signal(signal.SIGINT, signal.SIG_DFL)

from app.cli import main  # noqa: E402  (after the handler)

raise SystemExit(main())
