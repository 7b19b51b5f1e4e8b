"""The live demo's CPUs: the control process on a core of its own, the server off it.

Measured on a 2-vCPU VM (docs/results.md, "The wake-up after a sleep"): the live
loop's cycle took up to 2.5x its back-to-back CPU time after the 0.6-0.8 ms sleep
between two cycles.  Two causes add up: a vCPU idle for longer than the
hypervisor's halt-polling window is descheduled and comes back on cold caches,
and a vCPU the scheduler lends to the server's threads meanwhile comes back with
the server's data in its caches.  The first is removed by sleeping in short
pieces (:data:`app.runtime.control_loop.SLEEP_CHUNK_S`), the second by keeping
the server's threads off the control loop's CPU.  Neither helps alone; together
they cut the control process's CPU a cycle by 20-25 % with no client and by 5-10 %
with three clients dragging (whose processes, like a browser's, are not moved).

:func:`split` picks the CPUs from those this process may use (the highest one for
the control process, the rest for the server); with fewer than two there is no
split.  ``HQP_CPU_PINNING=off`` turns the split off.  Linux only (elsewhere
:func:`split` returns ``None``).  On a CPU of its own the control thread also asks
for real-time scheduling (:func:`realtime_priority`; ``HQP_REALTIME=off``: not).
"""

from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass

PINNING_ENV = "HQP_CPU_PINNING"
"""Environment variable: ``off`` leaves every process on every CPU."""
CONTROL_CPU_ENV = "HQP_CONTROL_CPU"
"""Environment variable the server sets for its control process: the CPU it runs on."""
REALTIME_ENV = "HQP_REALTIME"
"""Environment variable: ``off`` keeps the control thread an ordinary thread on its
CPU (:func:`realtime_priority`)."""
CONTROL_REALTIME_PRIORITY = 10
"""``SCHED_FIFO`` priority of the control thread on a CPU of its own (1-99; the
kernel's own real-time threads run at 50-99)."""
BRIDGE_REALTIME_PRIORITY = 5
"""``SCHED_FIFO`` priority of the control process's other thread, the bridge that
receives the inputs and sends the snapshots: below the control thread, above every
ordinary thread.  It shares the GIL with the control thread; as an ordinary thread
it was preempted while it held the GIL and the control thread waited for it (steps
of 25-31 ms wall for 2 ms of CPU in a 20-minute soak, docs/results.md)."""


@dataclass(frozen=True)
class CpuSplit:
    """The control process's CPU and the server's CPUs."""

    control: int
    server: frozenset[int]
    before: frozenset[int]
    """The server's CPUs before the split (restored by :func:`restore`)."""

    def text(self) -> str:
        others = ", ".join(str(c) for c in sorted(self.server))
        return f"control loop on CPU {self.control}, the server on CPU {others}"


def split(environ: dict[str, str] | None = None) -> CpuSplit | None:
    """The split of this process's CPUs, or ``None`` (fewer than two CPUs, pinning
    turned off, or no affinity control on this system)."""
    env = os.environ if environ is None else environ
    if env.get(PINNING_ENV, "").strip().lower() in ("off", "0", "false", "no"):
        return None
    getaffinity = getattr(os, "sched_getaffinity", None)
    if getaffinity is None:
        return None
    allowed = frozenset(getaffinity(0))
    if len(allowed) < 2:
        return None
    control = max(allowed)
    return CpuSplit(control, allowed - {control}, allowed)


def pin_process(cpus: frozenset[int] | set[int]) -> bool:
    """Move every thread of this process to ``cpus`` (threads started later inherit
    it from the thread that starts them); whether it could."""
    setaffinity = getattr(os, "sched_setaffinity", None)
    if setaffinity is None:
        return False
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        tids = [0]
    done = False
    for tid in tids:
        with contextlib.suppress(OSError):  # a thread that ended meanwhile
            setaffinity(tid, cpus)
            done = True
    return done


def unpin() -> bool:
    """Let this process run on every CPU again (a process started by a pinned one
    inherits its CPUs; the kernel keeps a container's limits)."""
    return pin_process(set(range(os.cpu_count() or 1)))


def restore(cpu_split: CpuSplit) -> None:
    """Give this process back the CPUs it had before the split."""
    pin_process(cpu_split.before)


def pin_control_process(environ: dict[str, str] | None = None) -> int | None:
    """In the control process, before it starts a thread: move to the CPU the server
    chose (:data:`CONTROL_CPU_ENV`); returns it, or ``None`` (none chosen, or the
    move failed)."""
    env = os.environ if environ is None else environ
    text = env.get(CONTROL_CPU_ENV, "")
    if not text.strip().isdigit():
        return None
    cpu = int(text)
    return cpu if pin_process({cpu}) else None


def realtime_priority(cpu: int | None, environ: dict[str, str] | None = None) -> int | None:
    """The real-time priority the control thread asks for: only on a CPU of its own
    (``cpu``, :func:`pin_control_process`'s answer) and unless :data:`REALTIME_ENV` is
    ``off``.

    A ``SCHED_FIFO`` thread runs as soon as it wakes, before any ordinary thread of
    its CPU (a simulated or real browser, a test run) that would otherwise hold it
    for a scheduler slice (up to a few ms); the server's threads are on the other
    CPUs.  The kernel keeps 5 % of every second for ordinary threads
    (``sched_rt_runtime_us``), so a loop that never sleeps cannot starve its CPU."""
    env = os.environ if environ is None else environ
    if cpu is None or env.get(REALTIME_ENV, "").strip().lower() == "off":
        return None
    return CONTROL_REALTIME_PRIORITY
