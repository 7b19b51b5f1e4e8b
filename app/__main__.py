"""``python -m app``: see :mod:`app.cli`.

A Ctrl-C while the package imports ends the process at once, without a traceback:
the package sets SIGINT's default action when it is imported as the ``-m`` target
(:mod:`app`); :func:`app.cli.main` puts Python's handler back for the commands, and
the server installs its own (:mod:`app.web.stop_signals`).
"""

from app.cli import main

raise SystemExit(main())
