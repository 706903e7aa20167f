"""The ``untraced`` marker (tests/conftest.py) under a real coverage run: a marked test's
lines are not measured, nor are the processes and pool workers it starts; an unmarked
test's are."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

MODULE = """
def traced():
    return 1


def untraced():
    return 2


def pooled_traced():
    return 3


def pooled_untraced():
    return 4
"""

TESTS = """
import multiprocessing
import subprocess
import sys
from concurrent.futures import ProcessPoolExecutor

import pytest

import measured


def _pooled(f):
    context = multiprocessing.get_context("fork")
    with ProcessPoolExecutor(max_workers=1, mp_context=context) as pool:
        return pool.submit(f).result()


def test_traced():
    assert measured.traced() == 1
    assert _pooled(measured.pooled_traced) == 3


@pytest.mark.untraced
def test_untraced():
    assert measured.untraced() == 2
    assert _pooled(measured.pooled_untraced) == 4
    child = "import os; print('COVERAGE_PROCESS_CONFIG' in os.environ)"
    out = subprocess.run([sys.executable, "-c", child], capture_output=True, text=True)
    assert out.stdout.strip() == "False"
"""

CONFIG = """
[tool.coverage.run]
source = ["measured"]
patch = ["subprocess"]
concurrency = ["thread", "multiprocessing"]
parallel = true

[tool.pytest.ini_options]
markers = ["untraced: tracer stopped"]
"""


def test_a_marked_test_and_its_processes_are_not_measured(tmp_path: Path) -> None:
    (tmp_path / "measured.py").write_text(MODULE)
    (tmp_path / "test_it.py").write_text(TESTS)
    (tmp_path / "pyproject.toml").write_text(CONFIG)
    shutil.copy(REPO / "tests" / "conftest.py", tmp_path / "conftest.py")
    # This suite may itself run under coverage: the inner run is a coverage of its own.
    env = {k: v for k, v in os.environ.items() if not k.startswith("COVERAGE_")}
    env["PYTHONPATH"] = str(tmp_path)

    def run(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [sys.executable, "-m", "coverage", *args],
            cwd=tmp_path,
            env=env,
            capture_output=True,
            text=True,
            timeout=120,
        )

    tested = run("run", "-m", "pytest", "-q", "-p", "no:cacheprovider", "test_it.py")
    assert tested.returncode == 0, tested.stdout + tested.stderr
    assert "2 passed" in tested.stdout
    assert run("combine", "-q").returncode == 0
    assert run("json", "-q", "-o", "cov.json").returncode == 0
    lines = json.loads((tmp_path / "cov.json").read_text())["files"]["measured.py"]
    source = MODULE.splitlines()
    executed = {source[n - 1].strip() for n in lines["executed_lines"]}
    missing = {source[n - 1].strip() for n in lines["missing_lines"]}
    assert {"return 1", "return 3"} <= executed
    assert {"return 2", "return 4"} <= missing
