"""ruff (lint + import order) and mypy over the package: part of the test command."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=600)


def test_ruff_clean() -> None:
    """``ruff check app tests`` reports nothing (config in pyproject.toml)."""
    res = _run("ruff", "check", "app", "tests")
    assert res.returncode == 0, res.stdout + res.stderr


def test_mypy_clean() -> None:
    """``mypy app`` finds no type errors."""
    res = _run("mypy", "app")
    assert res.returncode == 0, res.stdout + res.stderr
