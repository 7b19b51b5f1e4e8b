"""The Docker image end to end: build, run, serve, one drag through the wire client, stop.

Marked ``docker`` and left out of the README's test command; ``.ci/run`` runs it
after the main suite, once it has a Docker engine (``--network host`` for build
and run: the engine may have no bridge network).  Without an engine the test
skips, unless ``HQP_DOCKER_TEST=1`` (set by ``.ci/run``), where that is a failure.
The build reuses Docker's layer cache: after a source edit only the wheel, its
install and the kernel compile are redone.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import pytest

from tests.support import ROOT, http_status, poll

pytestmark = pytest.mark.docker

IMAGE = "hqp-surgery"
BUILD_TIMEOUT_S = 1800.0
"""Bail-out of ``docker build`` [s] (a cold build downloads the dependencies)."""
BAIL_OUT_S = 60.0
START_LIMIT_S = 5.0
"""``docker run`` must serve HTTP 200 within this [s] (kernels compiled at build time)."""
STOP_LIMIT_S = 10.0
"""``docker stop`` (SIGTERM) must see the container exit within this [s]."""


def _docker(*args: str, timeout: float = BAIL_OUT_S) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["docker", *args], capture_output=True, text=True, timeout=timeout,
                          stdin=subprocess.DEVNULL)


def _engine_ready() -> bool:
    if shutil.which("docker") is None:
        return False
    try:
        return _docker("info", timeout=30).returncode == 0
    except subprocess.TimeoutExpired:
        return False


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def image() -> str:
    if not _engine_ready():
        if os.environ.get("HQP_DOCKER_TEST") == "1":
            pytest.fail("HQP_DOCKER_TEST=1 but no Docker engine answers `docker info`")
        pytest.skip("no Docker engine (docker info failed)")
    start = time.monotonic()
    res = _docker("build", "--network", "host", "-t", IMAGE, str(ROOT), timeout=BUILD_TIMEOUT_S)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    size = _docker("image", "inspect", "-f", "{{.Size}}", IMAGE).stdout.strip()
    print(f"\ndocker build: {time.monotonic() - start:.1f} s, image {int(size) / 1e6:.0f} MB")
    return IMAGE


@dataclass
class Container:
    name: str
    port: int
    started: float
    served_after_s: float


@pytest.fixture(scope="module")
def container(image: str) -> Iterator[Container]:
    port = _free_port()
    name = f"hqp-surgery-test-{os.getpid()}"
    started = time.monotonic()
    res = _docker("run", "-d", "--name", name, "--network", "host",
                  "-e", "HQP_HOST=127.0.0.1", "-e", f"HQP_PORT={port}", image)
    assert res.returncode == 0, res.stderr
    try:
        served = poll(lambda: http_status(port) == 200, BAIL_OUT_S)
        served_after = time.monotonic() - started
        assert served, _docker("logs", name).stdout
        print(f"\ndocker run -> HTTP 200 after {served_after:.2f} s")
        yield Container(name, port, started, served_after)
    finally:
        _docker("rm", "-f", name)


def test_runs_as_a_non_root_user_who_owns_its_home(image: str) -> None:
    res = _docker("run", "--rm", "--network", "host", image, "sh", "-c",
                  "id -u; stat -c %u \"$HOME\" \"$HOME/.cache\"; python -c "
                  "\"import app; print(app.__file__)\"")
    assert res.returncode == 0, res.stderr
    uid, home_owner, cache_owner, module = res.stdout.split()
    assert uid != "0" and home_owner == uid and cache_owner == uid
    assert "site-packages" in module  # a wheel install, not the source tree


def test_serves_within_the_limit_and_a_drag_moves_the_tool(container: Container) -> None:
    from app.devtools.wire_client import WireClient

    assert container.served_after_s < START_LIMIT_S, \
        f"HTTP 200 only after {container.served_after_s:.1f} s"
    names = ("/left/target", "/left/tool_tip")
    client = WireClient(f"http://127.0.0.1:{container.port}").connect()
    try:
        assert client.wait_for(lambda c: all(n in c.positions for n in names), BAIL_OUT_S), \
            "the client did not receive the scene"
        print(f"\nthe scene reached the wire client {time.monotonic() - container.started:.2f} s "
              f"after docker run")
        goal = client.world_pose("/left/target").translation + np.array([0.01, 0.0, 0.0])
        client.drag("/left/target", goal, client.orientations["/left/target"], steps=5)

        def tip_error() -> float:
            return float(np.linalg.norm(client.world_pose("/left/tool_tip").translation - goal))

        assert poll(lambda: tip_error() < 1e-3, BAIL_OUT_S), \
            f"tip still {tip_error() * 1e3:.2f} mm from the target"
        assert client.non_finite == []
    finally:
        client.close()
    logs = _docker("logs", container.name)
    assert "first start" not in logs.stderr + logs.stdout  # compiled at build time


def test_healthcheck_reports_healthy(container: Container) -> None:
    def health() -> str:
        return _docker("inspect", "-f", "{{.State.Health.Status}}", container.name).stdout.strip()

    assert poll(lambda: health() == "healthy", BAIL_OUT_S), health()


def test_sigterm_stops_the_container_in_time(container: Container) -> None:
    start = time.monotonic()
    res = _docker("stop", "--time", str(int(STOP_LIMIT_S)), container.name)
    took = time.monotonic() - start
    assert res.returncode == 0, res.stderr
    print(f"\ndocker stop: exited after {took:.2f} s")
    code = _docker("inspect", "-f", "{{.State.ExitCode}}", container.name).stdout.strip()
    logs = _docker("logs", container.name).stdout
    assert code == "0", f"exit code {code} (137: killed after the grace period)\n{logs}"
    assert took < STOP_LIMIT_S
    assert "stopped" in logs
