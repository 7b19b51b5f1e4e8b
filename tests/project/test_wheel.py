"""The wheel as a new user gets it: built from the checkout, installed (not editable)
into a fresh virtual environment, used from an empty directory.

The wheel must carry the tool URDF and the built-in scenarios (``app.assets``,
``app.scenarios``) and every module of ``app``.  Installing its dependencies
afresh would download ~400 MB per run, so the fresh environment gets the wheel
alone (``--no-deps``) and then sees this test environment's third-party packages
through a ``.pth`` line (a ``.pth`` line adds a directory to ``sys.path`` but runs
none of that directory's own ``.pth`` files, so the editable install of the
checkout stays invisible).  The kernels compile afresh (new location, empty
cache), which is most of this test's ~30-60 s.
"""

from __future__ import annotations

import http.client
import json
import os
import signal
import subprocess
import sys
import sysconfig
import time
import venv
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
import tomllib

from tests.support import ROOT

pytestmark = pytest.mark.slow

TIMEOUT_S = 300.0
"""Bail-out of one command [s] (the compile takes ~10-20 s of CPU, more when loaded)."""


@dataclass
class Install:
    python: Path
    workdir: Path
    cache: Path
    env: dict[str, str]

    def run(self, *args: str, timeout: float = TIMEOUT_S) -> subprocess.CompletedProcess[str]:
        return subprocess.run([str(self.python), *args], cwd=self.workdir, env=self.env,
                              capture_output=True, text=True, timeout=timeout,
                              stdin=subprocess.DEVNULL)


def _test_env_pth() -> list[str]:
    """``.pth`` lines giving another environment this one's third-party packages: its
    site-packages, and what its own ``.pth`` files add (cmeel's prefix for pinocchio),
    except the editable install of this checkout."""
    site = Path(sysconfig.get_paths()["purelib"])
    lines = [f"{site}\n"]
    for pth in sorted(site.glob("*.pth")):
        if pth.name.startswith("__editable__"):
            continue
        for line in pth.read_text().splitlines():
            if line.startswith(("import ", "import\t")):
                lines.append(line + "\n")
            elif line.strip() and not line.startswith("#"):
                lines.append(f"{(site / line.strip()).resolve()}\n")
    return lines


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("dist")
    res = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet",
                          "--wheel-dir", str(out), str(ROOT)],
                         capture_output=True, text=True, timeout=TIMEOUT_S)
    assert res.returncode == 0, res.stderr
    (path,) = out.glob("hqp_surgery-*.whl")
    return path


@pytest.fixture(scope="module")
def install(wheel: Path, tmp_path_factory: pytest.TempPathFactory) -> Install:
    base = tmp_path_factory.mktemp("fresh")
    venv.EnvBuilder(with_pip=True).create(base / "venv")
    python = base / "venv" / "bin" / "python"
    res = subprocess.run([str(python), "-m", "pip", "install", "--no-deps", "--quiet",
                          str(wheel)], capture_output=True, text=True, timeout=TIMEOUT_S)
    assert res.returncode == 0, res.stderr
    purelib = subprocess.run([str(python), "-c", "import sysconfig; "
                              "print(sysconfig.get_paths()['purelib'])"],
                             capture_output=True, text=True, check=True).stdout.strip()
    # after the install: pip must not see (and try to replace) the editable checkout
    (Path(purelib) / "zz_test_env_packages.pth").write_text("".join(_test_env_pth()))
    workdir = base / "empty"
    workdir.mkdir()
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "NUMBA_CACHE_DIR", "VIRTUAL_ENV")}
    env["XDG_CACHE_HOME"] = str(base / "cache")
    return Install(python, workdir, base / "cache", env)


def test_wheel_carries_every_module_and_the_data(wheel: Path) -> None:
    names = set(zipfile.ZipFile(wheel).namelist())
    modules = {p.relative_to(ROOT).as_posix() for p in (ROOT / "app").rglob("*.py")}
    assert modules <= names, sorted(modules - names)
    assert "app/assets/surgical_tool.urdf" in names
    meshes = {f"app/assets/{p.name}" for p in (ROOT / "assets").glob("*.stl")}
    assert meshes and meshes <= names, sorted(meshes - names)
    scenarios = {f"app/scenarios/{p.name}" for p in (ROOT / "scenarios").glob("*.toml")}
    assert scenarios and scenarios <= names
    packages = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"][
        "packages"]
    on_disk = {".".join(p.parent.relative_to(ROOT).parts) for p in
               (ROOT / "app").rglob("__init__.py")}
    assert on_disk | {"app.assets", "app.scenarios"} == set(packages)


def test_app_is_imported_from_the_wheel(install: Install) -> None:
    res = install.run("-c", "import app, app.resources as r; print(app.__file__); "
                            "print(r.assets_dir()); print(r.scenario_dir())")
    assert res.returncode == 0, res.stderr
    site = install.python.parent.parent
    for line in res.stdout.split():
        assert Path(line).resolve().is_relative_to(site.resolve()), res.stdout
    res = install.run("-m", "app", "--help")
    assert res.returncode == 0 and "compile" in res.stdout, res.stderr


def test_compile_prints_the_notice_once_and_fills_the_cache(install: Install) -> None:
    res = install.run("-m", "app", "compile")
    assert res.returncode == 0, res.stderr
    notice = [line for line in res.stderr.splitlines() if line.startswith("first start")]
    assert len(notice) == 1 and str(install.cache) in notice[0], res.stderr
    assert f"cache: {install.cache}" in res.stdout
    print(res.stdout.strip())
    again = install.run("-m", "app", "compile")
    assert again.returncode == 0 and "first start" not in again.stderr, again.stderr


def test_run_and_bench_builtin_scenarios_by_name(install: Install) -> None:
    res = install.run("-m", "app", "run", "case1_tracking", "--out", "OUT",
                      "--set", "scenario.duration_s=0.05", "--no-plots")
    assert res.returncode == 0, res.stderr
    metrics = json.loads((install.workdir / "OUT" / "metrics.json").read_text())
    assert metrics["steps"] == 50 and metrics["failed_solves"] == 0
    res = install.run("-m", "app", "bench", "--json", "--cycles", "50", "--no-baselines")
    assert res.returncode == 0, res.stderr
    bench = json.loads(res.stdout.strip().splitlines()[-1])
    assert bench["cycles"] == 50
    res = install.run("-m", "app", "run", "no_such_case", "--out", "OUT2")
    assert res.returncode == 2 and res.stderr.count("\n") == 1 and "teleop" in res.stderr
    assert sorted(os.listdir(install.workdir)) == ["OUT"]


@pytest.fixture
def server(install: Install) -> Iterator[tuple[subprocess.Popen[str], int]]:
    proc = subprocess.Popen([str(install.python), "-m", "app", "--port", "0"],
                            cwd=install.workdir, env=install.env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        assert proc.stdout is not None
        port = 0
        deadline = time.monotonic() + TIMEOUT_S
        while time.monotonic() < deadline and not port:
            line = proc.stdout.readline()
            assert line, "the server exited before serving"
            if line.startswith("serving "):
                port = int(line.split("(")[0].rsplit(":", 1)[1])
        yield proc, port
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


def test_the_live_demo_serves_and_stops_on_sigterm(server: tuple[subprocess.Popen[str], int]
                                                   ) -> None:
    proc, port = server
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    conn.request("GET", "/")
    assert conn.getresponse().status == 200
    conn.close()
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 0 and "stopped" in out, out
