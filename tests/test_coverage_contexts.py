"""tests/coverage_contexts.py: the context handed to subprocesses, and the proposal of
tests that can run untraced."""

from __future__ import annotations

from coverage.config import CoverageConfig

from tests.coverage_contexts import _with_context, untraceable


def test_the_subprocess_config_carries_the_context_and_keeps_the_rest() -> None:
    config = CoverageConfig()
    config.concurrency = ["thread", "multiprocessing"]
    config.parallel = True
    back = CoverageConfig.deserialize(_with_context(config.serialize(), "sub:tests/t.py::x"))
    assert back.context == "sub:tests/t.py::x"
    assert back.concurrency == ["thread", "multiprocessing"] and back.parallel is True


def test_a_test_is_proposed_only_while_every_line_stays_reached() -> None:
    by_test = {
        "a": {("m.py", 1), ("m.py", 2)},
        "b": {("m.py", 2), ("m.py", 3)},
        "c": {("m.py", 1), ("m.py", 3)},
        "d": set(),  # untraced already: nothing to gain
        "": {("m.py", 4)},  # import time
    }
    cost = {"a": 5.0, "b": 3.0, "c": 1.0, "d": 9.0}
    # a first: lines 1 and 2 stay reached by c and b; then b's line 2 and c's line 1
    # are reached by nobody else.
    assert untraceable(by_test, cost) == ["a"]
    assert untraceable(by_test, cost, keep=["a"]) == ["b"]
    assert untraceable({**by_test, "e": {("m.py", 4)}}, {**cost, "e": 0.5}) == ["a", "e"]
