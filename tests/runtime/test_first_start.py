"""The first start of a fresh install (app.runtime.first_start), with real processes.

Each test gets an empty numba cache of its own (``NUMBA_CACHE_DIR``), so it sees what a
fresh install sees: the kernels compile in child processes while the page answers.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from app.devtools.wire_client import WireClient
from app.runtime.first_start import KernelCompile, compiled_count, kernel_count

ROOT = Path(__file__).resolve().parents[2]
STOP_S = 5.0


def _env(cache: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["NUMBA_CACHE_DIR"] = str(cache)
    env["PYTHONUNBUFFERED"] = "1"
    return env


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _http_ok(port: int) -> bool:
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=1.0) as r:
            return r.status == 200
    except OSError:
        return False


def _compile_children(cache: Path) -> list[int]:
    """Processes compiling into ``cache`` (``app compile --part``)."""
    found = []
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
            env = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"--part" in cmd and f"NUMBA_CACHE_DIR={cache}".encode() in env:
            found.append(int(pid))
    return found


def _serve(cache: Path, port: int, log: Path) -> subprocess.Popen[bytes]:
    return subprocess.Popen([sys.executable, "-m", "app", "--port", str(port)], cwd=ROOT,
                            env=_env(cache), stdout=log.open("wb"), stderr=subprocess.STDOUT)


def _wait(predicate, timeout_s: float) -> bool:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.1)
    return bool(predicate())


def test_kernel_count_counts_the_decorated_kernels(tmp_path: Path) -> None:
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "a.py").write_text("@njit(cache=True)\ndef f(): pass\n\n# @njit(cache=True)\n")
    (pkg / "sub" / "b.py").write_text("@njit(cache=True, error_model='numpy')\ndef g(): pass\n"
                                      "@njit\ndef h(): pass\n")
    assert kernel_count(pkg) == 2
    assert kernel_count() >= 40
    assert compiled_count(tmp_path / "missing") == 0


def test_first_start_answers_and_shows_progress_while_compiling(tmp_path: Path) -> None:
    cache, port, log = tmp_path / "cache", _free_port(), tmp_path / "serve.log"
    proc = _serve(cache, port, log)
    try:
        assert _wait(lambda: _http_ok(port) or proc.poll() is not None, 60.0)
        assert proc.poll() is None, log.read_text()
        assert "serving " not in log.read_text(), "the page answered only once it ran"
        assert _wait(lambda: bool(_compile_children(cache)), 10.0), "no compile while it answers"
        with WireClient(f"ws://127.0.0.1:{port}").connect() as client:
            def progress_shown(c: WireClient) -> bool:
                return any("compiling the controller's kernels" in str(
                    m.get("props", {}).get("_markdown", "")) and " of " in str(
                    m.get("props", {}).get("_markdown", "")) for m in c.gui_values())
            assert client.wait_for(progress_shown, 30.0), client.gui_values()
        assert _wait(lambda: "serving " in log.read_text() or proc.poll() is not None, 300.0)
        assert proc.poll() is None, log.read_text()
        text = log.read_text()
        assert "answers; First start of this version" in text
        # The loop runs on the compiled kernels: the panel's scene arrives.
        with WireClient(f"ws://127.0.0.1:{port}").connect() as client:
            assert client.wait_for(lambda c: bool(c.names("/target")), 30.0), client.names()
    finally:
        proc.send_signal(signal.SIGTERM)
        code = proc.wait(timeout=30)
    assert code == 0, log.read_text()[-2000:]
    assert _wait(lambda: not _compile_children(cache), STOP_S), "a compile outlived the app"


def test_a_stop_signal_during_the_first_start_compile_stops_everything(tmp_path: Path) -> None:
    cache, port, log = tmp_path / "cache", _free_port(), tmp_path / "serve.log"
    proc = _serve(cache, port, log)
    try:
        assert _wait(lambda: _http_ok(port) or proc.poll() is not None, 60.0)
        assert _wait(lambda: bool(_compile_children(cache)), 10.0)
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        code = proc.wait(timeout=30)
        took = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
    assert code == 0, log.read_text()[-2000:]
    assert took <= STOP_S, f"stopped after {took:.1f} s"
    assert _wait(lambda: not _compile_children(cache), STOP_S), "a compile outlived the app"
    assert not _http_ok(port)


def test_a_failing_compile_is_one_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A compile child that fails (here: a scenario it cannot read) is reported with
    its last error line, not waited for forever."""
    bad = tmp_path / "bad.toml"
    bad.write_text("[scenario\n")
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "cache"))
    job = KernelCompile(bad)
    try:
        assert _wait(lambda: job.poll().failed, 120.0)
        assert not job.poll().ready
        assert "bad.toml" in job.error()
    finally:
        job.kill()


def test_a_killed_app_leaves_no_compile_behind(tmp_path: Path) -> None:
    """SIGKILL gives the app no chance to stop its children (nor does a stop signal
    that lands while a child is being started): each child ends itself once the
    process that started it is gone."""
    cache, port, log = tmp_path / "cache", _free_port(), tmp_path / "serve.log"
    proc = _serve(cache, port, log)
    try:
        assert _wait(lambda: len(_compile_children(cache)) == 2 or proc.poll() is not None,
                     60.0), log.read_text()
        assert proc.poll() is None, log.read_text()
    finally:
        proc.kill()
        proc.wait(timeout=30)
    assert _wait(lambda: not _compile_children(cache), 2.0), "a compile outlived the app"
