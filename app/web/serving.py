"""What ``serve`` (:func:`app.web.server.serve`) does once the app runs, and how it
stops it: the achieved rates printed every :data:`REPORT_PERIOD_S`, the control
process watched every :data:`CONTROL_CHECK_S` (the pages told when it died), the
app stopped under the stop watchdog (:mod:`app.web.stop_signals`).
"""

from __future__ import annotations

import sys
import time
from typing import Protocol

from app.web.stop_signals import StopRequested, StopSignals

REPORT_PERIOD_S = 10.0
"""How often ``serve`` prints the achieved rates [s]."""
CONTROL_CHECK_S = 0.2
"""How often ``serve`` checks that the control process is alive [s]."""
CONTROL_DIED_NOTICE_S = 1.0
"""How long the pages are told that the control process died before the server
exits [s]."""


class ServedApp(Protocol):
    """What of :class:`app.web.server.LiveApp` is used here."""

    def control_failure(self) -> str | None: ...

    def tell_pages(self, text: str) -> None: ...

    def report(self) -> str: ...

    def stop(self) -> None: ...


def serve_until_stopped(app: ServedApp, signals: StopSignals) -> int:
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


def stop_bounded(app: ServedApp | None, signals: StopSignals) -> None:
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
