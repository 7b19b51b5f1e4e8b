"""Stopping always stops: bursts of real SIGINT / SIGTERM sent to a real server
process at random moments of its start-up, run and shutdown; a control process
that dies; the lock-free handler in-process.

Timeouts here are the behaviour under test (the process must end within
:data:`END_WITHIN_S` of the first signal), not performance figures: a clean stop
takes well under a second, the watchdog ends a stuck one at 4 s.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from app.web.stop_signals import StopRequested, StopSignals
from tests.support import ROOT, poll
from tests.web.test_web_fuzz import status_text
from tests.web.test_web_server import free_port, port_bindable, port_refuses

END_WITHIN_S = 5.0
"""A server must have ended this long after the first stop signal [s]."""
BAIL_OUT_S = 60.0


def _children(pid: int) -> list[int]:
    path = Path(f"/proc/{pid}/task/{pid}/children")
    try:
        return [int(p) for p in path.read_text().split()]
    except OSError:
        return []


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def _server(port: int) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "app", "--port", str(port)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(6))
def test_any_burst_of_stop_signals_ends_the_server_and_frees_the_port(seed: int) -> None:
    """1-6 signals of either kind, 0-0.4 s apart, from 0.5 s into start-up to 6 s
    (running): the process ends within END_WITHIN_S of the first one, the port is
    free and the control process is gone too."""
    rng = random.Random(seed)
    port = free_port()
    proc = _server(port)
    try:
        time.sleep(rng.uniform(0.5, 6.0))
        children = _children(proc.pid)
        burst = [rng.choice((signal.SIGINT, signal.SIGTERM)) for _ in range(rng.randint(1, 6))]
        t0 = time.monotonic()
        for sig in burst:
            if proc.poll() is not None:
                break
            proc.send_signal(sig)
            time.sleep(rng.uniform(0.0, 0.4))
        try:
            out, _ = proc.communicate(timeout=END_WITHIN_S - (time.monotonic() - t0))
        except subprocess.TimeoutExpired:
            pytest.fail(f"seed {seed}: the server did not end within {END_WITHIN_S} s of "
                        f"{[s.name for s in burst]}")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    # Ended by a signal it had stopped handling (interpreter shutdown) or cleanly;
    # never the watchdog's forced exit, never a traceback.
    assert proc.returncode in (0, -signal.SIGINT, -signal.SIGTERM, 130), out
    assert "Traceback" not in out and "Exception ignored" not in out, out
    assert port_refuses(port) and port_bindable(port)
    assert poll(lambda: not any(_alive(c) for c in children), END_WITHIN_S), children


@pytest.mark.slow
def test_a_dead_control_process_is_told_to_every_page_and_ends_the_server() -> None:
    """The control child killed: the pages read why within 1 s (polled here with a
    bail-out), then the server exits with 1 and frees its port."""
    from app.devtools.wire_client import WireClient

    port = free_port()
    proc = _server(port)
    client: WireClient | None = None
    try:
        assert poll(lambda: not port_refuses(port) or proc.poll() is not None, BAIL_OUT_S)
        client = WireClient(f"ws://127.0.0.1:{port}").connect()
        assert client.wait_for(lambda c: "/left/target" in c.positions, BAIL_OUT_S)
        assert poll(lambda: bool(_children(proc.pid)), BAIL_OUT_S)
        child = _children(proc.pid)[0]
        os.kill(child, signal.SIGKILL)
        assert client.wait_for(lambda c: "control process exited" in status_text(c),
                               BAIL_OUT_S), status_text(client)
        out, _ = proc.communicate(timeout=BAIL_OUT_S)
    finally:
        if client is not None:
            client.close()
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 1, out
    assert "error: the control process exited (code -9)" in out
    assert port_refuses(port) and port_bindable(port)


def test_the_handler_takes_no_lock_and_survives_a_flood() -> None:
    """Signals sent to this process as fast as possible, so they land inside the
    handler: they are counted, :meth:`wait` wakes, nothing blocks; during start-up a signal raises
    StopRequested, once running it does not."""
    with StopSignals(deadline_s=60.0) as signals:
        with pytest.raises(StopRequested):
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(1.0)  # the handler runs at the next bytecode
        signals.running()
        for _ in range(200):
            os.kill(os.getpid(), signal.SIGINT)
            os.kill(os.getpid(), signal.SIGTERM)
        assert signals.wait(5.0)
        assert 2 <= signals.count <= 401  # pending signals of one kind coalesce
        signals.finished()
    assert signal.getsignal(signal.SIGTERM) is not None


def test_a_signal_inside_a_callback_from_c_is_kept_for_the_checkpoint() -> None:
    """During start-up a signal that lands inside a callback C code called (here
    llvmlite's object-cache callback, which LLVM calls while numba stores or loads a
    kernel: ctypes printed the StopRequested raised there as "Exception ignored" and
    dropped it) is not raised there but counted, and the next checkpoint raises it."""
    import llvmlite.binding as llvm
    import numba  # noqa: F401  (llvmlite initialised as in the app)

    llvm.initialize_native_target()
    llvm.initialize_native_asmprinter()
    machine = llvm.Target.from_default_triple().create_target_machine()
    engine = llvm.create_mcjit_compiler(llvm.parse_assembly(
        "define i32 @f() {\n  ret i32 1\n}\n"), machine)
    raised_inside: list[bool] = []

    with StopSignals(deadline_s=60.0) as signals:
        def notify(module: object, buffer: bytes) -> None:
            try:
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(0.2)  # the handler runs here, inside the callback
                raised_inside.append(False)
            except StopRequested:
                raised_inside.append(True)

        engine.set_object_cache(notify, None)
        engine.finalize_object()
        assert raised_inside == [False]
        assert signals.count == 1
        with pytest.raises(StopRequested):
            signals.checkpoint()
        signals.running()
        signals.finished()


def test_a_signal_inside_an_import_is_kept_for_the_checkpoint(tmp_path: Path,
                                                               monkeypatch: pytest.MonkeyPatch
                                                               ) -> None:
    """A signal that lands while a module imports is not raised inside it (that left
    trimesh half imported and the stop failed with a TypeError) but counted: the import
    completes and the next checkpoint raises it."""
    (tmp_path / "hqp_slow_module.py").write_text(
        "import os, signal, time\n"
        "os.kill(os.getpid(), signal.SIGTERM)\n"
        "time.sleep(0.2)  # the handler runs here, inside the import\n"
        "COMPLETE = True\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with StopSignals(deadline_s=60.0) as signals:
        import hqp_slow_module  # type: ignore[import-not-found]

        assert hqp_slow_module.COMPLETE and signals.count == 1
        with pytest.raises(StopRequested):
            signals.checkpoint()
        signals.running()
        signals.finished()
    sys.modules.pop("hqp_slow_module", None)


@pytest.mark.parametrize("delay_s", [0.1, 0.25, 0.5, 0.8])
def test_ctrl_c_while_the_package_imports_ends_it_without_a_traceback(delay_s: float) -> None:
    """SIGINT before the server's handlers exist (the package still importing): the
    process ends by the signal at once, printing nothing (Python's KeyboardInterrupt
    inside a library's import printed a traceback).  From 0.1 s: the interpreter's
    own start, before the package's first line, keeps Python's handler."""
    proc = _server(free_port())
    time.sleep(delay_s)
    proc.send_signal(signal.SIGINT)
    try:
        out, _ = proc.communicate(timeout=END_WITHIN_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode in (0, -signal.SIGINT, 130), out
    assert "Traceback" not in out and "Exception ignored" not in out, out
