"""``serve``, the CLI's live server: what it does once the app runs, and how it
stops it: the achieved rates printed every :data:`REPORT_PERIOD_S`, the control
process watched every :data:`CONTROL_CHECK_S` (the pages told when it died), the
app stopped under the stop watchdog (:mod:`app.web.stop_signals`).
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from app.runtime import cores
from app.web.access import ACCESS_CODE_ENV, access_code_for
from app.web.server import LiveApp
from app.web.stop_signals import StopRequested, StopSignals

REPORT_PERIOD_S = 10.0
"""How often ``serve`` prints the achieved rates [s]."""
CONTROL_CHECK_S = 0.2
"""How often ``serve`` checks that the control process is alive [s]."""
CONTROL_DIED_NOTICE_S = 1.0
"""How long the pages are told that the control process died before the server
exits [s]."""


def serve_until_stopped(app: LiveApp, signals: StopSignals) -> int:
    """Report the rates every :data:`REPORT_PERIOD_S` until a stop signal (0) or the
    control process's death (1)."""
    next_report = time.monotonic() + REPORT_PERIOD_S
    while not signals.wait(CONTROL_CHECK_S):
        died = app.control_failure()
        if died is not None:
            print(f"error: {died}; the server stops", file=sys.stderr, flush=True)
            app.tell_pages(f"{died}: the server stops. The arms no longer move; "
                           f"start the demo again.")
            signals.wait(CONTROL_DIED_NOTICE_S)
            return 1
        if time.monotonic() >= next_report:
            next_report += REPORT_PERIOD_S
            print(app.report(), flush=True)
    return 0


def stop_bounded(app: LiveApp | None, signals: StopSignals) -> None:
    """Stop ``app`` under the stop watchdog; a signal meanwhile changes nothing."""
    while True:  # a first signal exactly here may still raise once
        try:
            signals.running()
            break
        except StopRequested:
            continue
    if app is not None:
        app.stop()
    signals.finished()


def serve(scenario_path: Path, host: str, port: int, overrides: Sequence[str],
          record_dir: Path | None = None, allowed_origins: Sequence[str] = ()) -> int:
    """Serve the live app until SIGINT or SIGTERM; returns the exit code.

    Any number of stop signals, at any moment (start-up, running, shutdown), end
    the process within :data:`~app.web.stop_signals.STOP_DEADLINE_S`: the handler
    takes no lock (:mod:`app.web.stop_signals`).  If the control process dies,
    the pages are told so and the server exits with 1 (it is not restarted: a
    loop that died once is not trusted with the arms again without a person).

    Returns:
        0 after a stop signal; 1 when the control process died.

    Raises:
        HqpError: a bad scenario file or override (the CLI turns it into exit 2).
    """
    with StopSignals(restore=False) as signals:
        app: LiveApp | None = None
        code = 0
        try:
            access = access_code_for(host, os.environ.get(ACCESS_CODE_ENV))
            app = LiveApp(scenario_path, host, port, overrides, verbose=True,
                          access_code=access, record_dir=record_dir,
                          allowed_origins=allowed_origins, pin_cpus=True)
            signals.on_expiry(app.kill_control)
            app.checkpoint = signals.checkpoint
            app.start()
            signals.running()
            if port and app.port != port:
                print(f"port {port} is taken; serving on {app.port} instead", flush=True)
            print(f"serving {app.scenario_path.name} on {app.url} (Ctrl-C to stop)", flush=True)
            if app.cpu_split is not None:
                print(f"{app.cpu_split.text()} (${cores.PINNING_ENV}=off: no split)",
                      flush=True)
            if access is not None:
                print(f"access code: {access} (enter it in the panel to take control; "
                      f"viewers need none; ${ACCESS_CODE_ENV} sets it)", flush=True)
            code = serve_until_stopped(app, signals)
        except StopRequested:
            pass  # a stop signal during start-up
        finally:
            stop_bounded(app, signals)
    print("stopped", flush=True)
    return code
