"""Which lines each test reaches, its threads and subprocesses included, and what it costs:
the measurement behind the ``untraced`` marks (docs/testing.md, "Coverage").

    .venv/bin/python -m coverage erase
    .venv/bin/python -m coverage run -m pytest -q -n 2 --dist loadfile -p tests.coverage_contexts
    .venv/bin/python -m coverage combine -q
    .venv/bin/python -m tests.coverage_contexts .coverage tests-cpu.jsonl

As a pytest plugin (``-p tests.coverage_contexts``), while a test runs it names the test as
coverage's context: the xdist worker's (``Coverage.switch_context``, which every thread of
the worker records under) and the static context of every Python process the test
starts (``sub:`` and its node id, in the ``COVERAGE_PROCESS_CONFIG`` that coverage's
subprocess patch hands on). It appends each test's CPU seconds, its own and its waited-for
children's (``getrusage``), to ``tests-cpu.jsonl``. A test already marked ``untraced``
records no lines.

As a script it reads both and proposes, costliest first, the tests that can run untraced
without a line going unmeasured: a test qualifies when every line it reaches is reached
by another test still traced (or at import). Lines that only a slow or disturbed run
reaches move between runs, so the choice is checked on a whole coverage report after.
"""

from __future__ import annotations

import argparse
import base64
import contextlib
import json
import os
import resource
from collections import Counter, defaultdict
from collections.abc import Generator, Iterable
from pathlib import Path

import coverage
import pytest
from coverage.exceptions import CoverageException

#: What coverage's subprocess patch puts in each started process's environment.
_PROCESS_CONFIG = "COVERAGE_PROCESS_CONFIG"
_SUB = "sub:"
CPU_LOG = Path("tests-cpu.jsonl")

Line = tuple[str, int]


def _cpu_s() -> tuple[float, float]:
    own = resource.getrusage(resource.RUSAGE_SELF)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime, children.ru_utime + children.ru_stime


def _with_context(config: str, context: str) -> str:
    """coverage's serialised configuration (base64 of JSON) with a static context."""
    data = json.loads(base64.b64decode(config.encode()).decode())
    data["context"] = context
    return base64.b64encode(json.dumps(data).encode()).decode()


def _switch(cov: coverage.Coverage | None, context: str) -> None:
    if cov is not None:
        with contextlib.suppress(CoverageException):  # stopped: an untraced test
            cov.switch_context(context)


@pytest.hookimpl(wrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None) -> Generator:
    cov = coverage.Coverage.current()
    config = os.environ.get(_PROCESS_CONFIG)
    _switch(cov, item.nodeid)
    if config is not None:
        os.environ[_PROCESS_CONFIG] = _with_context(config, _SUB + item.nodeid)
    own0, children0 = _cpu_s()
    try:
        return (yield)
    finally:
        own1, children1 = _cpu_s()
        if config is not None:
            os.environ[_PROCESS_CONFIG] = config
        _switch(cov, "")
        with CPU_LOG.open("a") as log:
            log.write(
                json.dumps(
                    {"test": item.nodeid, "own_s": own1 - own0, "children_s": children1 - children0}
                )
                + "\n"
            )


def lines_by_test(data_file: Path) -> dict[str, set[Line]]:
    """Every test's lines (its subprocesses' under its name); import-time lines under ""."""
    data = coverage.CoverageData(str(data_file))
    data.read()
    by_test: dict[str, set[Line]] = defaultdict(set)
    for path in data.measured_files():
        for line, contexts in data.contexts_by_lineno(path).items():
            for context in contexts:
                by_test[context.removeprefix(_SUB)].add((path, line))
    return by_test


def untraceable(
    by_test: dict[str, set[Line]], cost_s: dict[str, float], keep: Iterable[str] = ()
) -> list[str]:
    """Costliest first, the tests whose every line a test still traced also reaches
    (``keep``: never proposed)."""
    reach = Counter(line for lines in by_test.values() for line in lines)
    chosen = []
    kept = set(keep)
    for test in sorted(cost_s, key=cost_s.__getitem__, reverse=True):
        lines = by_test.get(test, set())
        if test in kept or not lines or any(reach[x] < 2 for x in lines):
            continue
        chosen.append(test)
        reach.subtract(lines)
    return chosen


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("data", type=Path, help="the combined coverage data file")
    parser.add_argument("cpu", type=Path, help="the plugin's tests-cpu.jsonl")
    parser.add_argument("--min-cpu", type=float, default=2.0, help="s of CPU, own + children")
    args = parser.parse_args(argv)
    cost = {}
    for line in args.cpu.read_text().splitlines():
        row = json.loads(line)
        cost[row["test"]] = row["own_s"] + row["children_s"]
    cost = {t: c for t, c in cost.items() if c >= args.min_cpu}
    by_test = lines_by_test(args.data)
    for test in untraceable(by_test, cost, keep=[t for t in cost if "untraced_marker" in t]):
        print(f"{cost[test]:7.1f} s  {test}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
