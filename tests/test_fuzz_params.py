"""Property-based and bounded-time fuzzing of the parameter handler
(autopilot.params.ParameterRegistry): any name, any value, any parameter-file text never
raises, and every parameter stays within its range."""

from __future__ import annotations

import time

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.params import ParameterRegistry
from tests.test_gcs_link import _registry

FUZZ_S = 1.0  # the bounded-time target's budget in the suite, not a timing assertion


def _in_range(reg: ParameterRegistry) -> bool:
    return all(spec.minimum <= reg.get(spec.name) <= spec.maximum for spec in reg)


@settings(max_examples=300, deadline=None)
@given(
    name=st.one_of(st.text(max_size=20), st.sampled_from(["SMC_ETA", "LOOP_DIV"])),
    value=st.floats(),
)
def test_any_set_is_accepted_within_range_or_refused_with_a_reason(name: str, value: float) -> None:
    reg = _registry()
    result = reg.set(name, value)
    assert result.accepted or result.reason
    assert _in_range(reg)


@settings(max_examples=200, deadline=None)
@given(st.text(max_size=400))
def test_any_parameter_file_text_is_applied_or_reported_line_by_line(text: str) -> None:
    reg = _registry()
    problems = reg.apply_text(text)
    assert all(p.line >= 1 and p.reason for p in problems)
    assert _in_range(reg)


def test_random_parameter_files_for_a_bounded_time() -> None:
    rng = np.random.default_rng(1616)
    reg = _registry()
    names = [spec.name for spec in reg] + ["", "X" * 17, "SMC_ETA\x00"]
    values = ["nan", "inf", "-inf", "1e309", "0x10", "1_0", "", "--1", "3.5", "-0"]
    end = time.monotonic() + FUZZ_S
    while time.monotonic() < end:
        lines = []
        for _ in range(int(rng.integers(1, 20))):
            name = names[int(rng.integers(len(names)))]
            value = (
                values[int(rng.integers(len(values)))]
                if rng.random() < 0.5
                else repr(rng.normal() * 10.0 ** int(rng.integers(-3, 40)))
            )
            sep = [" ", ",", "\t", " # "][int(rng.integers(4))]
            lines.append(f"{name}{sep}{value}")
        reg.apply_text("\n".join(lines))
        assert _in_range(reg)
