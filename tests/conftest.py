"""Suite-wide hooks: the ``untraced`` marker.

``make test`` runs the suite under coverage.py, which roughly doubles the time of the
simulation code it traces. A test marked ``untraced`` runs with the tracer stopped, its
fixtures' setup and the processes it starts included: subprocesses get no
``COVERAGE_PROCESS_CONFIG`` (coverage's ``patch = subprocess``), and multiprocessing
children (process pools) the bootstrap coverage had replaced (its ``concurrency =
multiprocessing``). It is for the long simulations whose code faster tests already cover
(docs/testing.md, "Coverage", lists them and what each costs). Without coverage the
marker changes nothing.
"""

from __future__ import annotations

import multiprocessing.process
import os
from collections.abc import Generator

import pytest

#: What coverage's subprocess patch puts in the environment of every process started.
_SUBPROCESS_CONFIG = "COVERAGE_PROCESS_CONFIG"


def _running_coverage() -> object | None:
    try:
        import coverage
    except ImportError:
        return None
    return coverage.Coverage.current()


@pytest.hookimpl(wrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None) -> Generator:
    cov = _running_coverage() if item.get_closest_marker("untraced") else None
    if cov is None:
        return (yield)
    cov.stop()  # type: ignore[attr-defined]
    config = os.environ.pop(_SUBPROCESS_CONFIG, None)
    process = multiprocessing.process.BaseProcess
    patched = process._bootstrap  # type: ignore[attr-defined]
    process._bootstrap = _unpatched_bootstrap(patched)  # type: ignore[attr-defined]
    try:
        return (yield)
    finally:
        process._bootstrap = patched  # type: ignore[attr-defined]
        if config is not None:
            os.environ[_SUBPROCESS_CONFIG] = config
        cov.start()  # type: ignore[attr-defined]


def _unpatched_bootstrap(current: object) -> object:
    """multiprocessing's own process bootstrap, if coverage replaced it (forked children
    inherit the class as the parent has it), else ``current``."""
    try:
        from coverage import multiproc
    except ImportError:
        return current
    return getattr(multiproc, "original_bootstrap", current)
