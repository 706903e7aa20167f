"""Parameter registry: definitions, range checks, change hooks, stable indexes, files."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from autopilot.params import (
    ParameterError,
    ParameterRegistry,
    ParamSpec,
    UnknownParameterError,
)


def _registry() -> ParameterRegistry:
    reg = ParameterRegistry()
    reg.register(ParamSpec("SMC_ETA", 0.05, 0.0, 1.0, unit="ft/s^2", description="gain"))
    reg.register(ParamSpec("DEPTH_MAX", 60.0, 0.0, 300.0, unit="ft"))
    reg.register(ParamSpec("LOOP_DIV", 2, 1, 10, kind="int"))
    reg.register(ParamSpec("TANK_ENABLE", 1, 0, 1, kind="bool"))
    reg.register(
        ParamSpec("FS_ACTION", 0, 0, 4, kind="enum", choices={0: "off", 1: "warn", 4: "surface"})
    )
    return reg


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(name="smc_eta", default=0.0, minimum=0.0, maximum=1.0),
        dict(name="A" * 17, default=0.0, minimum=0.0, maximum=1.0),
        dict(name="", default=0.0, minimum=0.0, maximum=1.0),
        dict(name="X", default=0.0, minimum=2.0, maximum=1.0),
        dict(name="X", default=5.0, minimum=0.0, maximum=1.0),
        dict(name="X", default=math.nan, minimum=0.0, maximum=1.0),
        dict(name="X", default=0.5, minimum=0.0, maximum=1.0, kind="int"),
        dict(name="X", default=0, minimum=0, maximum=2, kind="bool"),
        dict(name="X", default=0, minimum=0, maximum=2, kind="enum"),
        dict(name="X", default=2, minimum=0, maximum=2, kind="enum", choices={0: "a", 1: "b"}),
        dict(name="X", default=0, minimum=0, maximum=2, choices={0: "a"}),
        dict(name="X", default=0, minimum=0, maximum=2, kind="double"),
    ],
)
def test_bad_definitions_are_refused(kwargs: dict) -> None:
    with pytest.raises(ParameterError):
        ParamSpec(**kwargs)


def test_sixteen_character_name_is_the_limit() -> None:
    assert ParamSpec("A" * 16, 0.0, 0.0, 1.0).name == "A" * 16


def test_duplicate_registration_is_refused() -> None:
    reg = _registry()
    with pytest.raises(ParameterError, match="DEPTH_MAX"):
        reg.register(ParamSpec("DEPTH_MAX", 1.0, 0.0, 2.0))
    assert reg.count == 5


def test_indexes_follow_registration_order() -> None:
    reg = _registry()
    names = [s.name for s in reg]
    assert names == ["SMC_ETA", "DEPTH_MAX", "LOOP_DIV", "TANK_ENABLE", "FS_ACTION"]
    assert len(reg) == reg.count == 5
    for i, name in enumerate(names):
        assert reg.index_of(name) == i
        assert reg.by_index(i).name == name
    with pytest.raises(UnknownParameterError):
        reg.by_index(5)
    with pytest.raises(UnknownParameterError):
        reg.by_index(-1)
    with pytest.raises(UnknownParameterError, match="NOPE"):
        reg.index_of("NOPE")
    with pytest.raises(UnknownParameterError):
        reg.get("NOPE")


def test_values_start_at_defaults_with_their_kind() -> None:
    reg = _registry()
    assert reg.get("SMC_ETA") == 0.05 and isinstance(reg.get("SMC_ETA"), float)
    assert reg.get("LOOP_DIV") == 2 and isinstance(reg.get("LOOP_DIV"), int)
    assert reg.get("TANK_ENABLE") == 1 and isinstance(reg.get("TANK_ENABLE"), int)


@pytest.mark.parametrize(
    ("name", "value", "reason"),
    [
        ("DEPTH_MAX", 300.5, "out of range"),
        ("DEPTH_MAX", -1.0, "out of range"),
        ("DEPTH_MAX", math.nan, "not finite"),
        ("DEPTH_MAX", math.inf, "not finite"),
        ("LOOP_DIV", 2.5, "not an integer"),
        ("TANK_ENABLE", 2.0, "out of range"),
        ("FS_ACTION", 3.0, "not one of"),
        ("NOPE", 1.0, "unknown parameter"),
    ],
)
def test_refused_values_keep_the_old_one(name: str, value: float, reason: str) -> None:
    reg = _registry()
    old = reg.get(name) if name in reg else None
    result = reg.set(name, value)
    assert not result.accepted
    assert reason in result.reason
    assert result.value_now == old
    if old is not None:
        assert reg.get(name) == old


def test_accepted_values_take_effect() -> None:
    reg = _registry()
    assert reg.set("DEPTH_MAX", 300.0).accepted  # the bound itself is inside
    assert reg.get("DEPTH_MAX") == 300.0
    result = reg.set("LOOP_DIV", 7.0)  # integral floats arrive from the wire
    assert result.accepted and result.value_now == 7 and isinstance(reg.get("LOOP_DIV"), int)
    assert reg.set("FS_ACTION", 4).accepted and reg.get("FS_ACTION") == 4


def test_on_change_sees_new_value_and_may_refuse() -> None:
    reg = ParameterRegistry()
    seen: list[float] = []

    def hook(v: float) -> None:
        seen.append(v)
        if v > 5:
            raise ValueError("unstable above 5")

    reg.register(ParamSpec("GAIN", 1, 0, 10, kind="int"), on_change=hook)
    assert seen == []  # not called for the default
    assert reg.set("GAIN", 3).accepted
    result = reg.set("GAIN", 8)
    assert not result.accepted and "unstable above 5" in result.reason
    assert result.value_now == 3 and reg.get("GAIN") == 3
    reg.set("GAIN", 11)  # out of range: refused before the hook
    assert seen == [3, 8]
    assert all(isinstance(v, int) for v in seen)


@given(st.floats(allow_nan=True, allow_infinity=True))
def test_set_accepts_exactly_the_range(value: float) -> None:
    reg = ParameterRegistry()
    reg.register(ParamSpec("X", 0.25, -2.0, 3.5))
    result = reg.set("X", value)
    inside = math.isfinite(value) and -2.0 <= value <= 3.5
    assert result.accepted == inside
    assert reg.get("X") == (value if inside else 0.25)


@given(
    st.floats(0.0, 1.0),
    st.floats(0.0, 300.0),
    st.integers(1, 10),
)
def test_file_round_trip_is_exact(eta: float, depth: float, div: int) -> None:
    reg = _registry()
    reg.set("SMC_ETA", eta)
    reg.set("DEPTH_MAX", depth)
    reg.set("LOOP_DIV", div)
    text = reg.dump_text()
    fresh = _registry()
    assert fresh.apply_text(text) == []
    assert [fresh.get(s.name) for s in fresh] == [reg.get(s.name) for s in reg]


def test_file_problems_are_reported_and_the_rest_applied(tmp_path) -> None:
    path = tmp_path / "vehicle.parm"
    path.write_text(
        "# tuned at sea state 6\n"
        "\n"
        "SMC_ETA 0.2   # comment after a value\n"
        "NOPE 1\n"
        "DEPTH_MAX 999\n"
        "LOOP_DIV,4\n"
        "TANK_ENABLE yes\n"
        "FS_ACTION 1 extra\n"
    )
    reg = _registry()
    problems = reg.load(path)
    assert [p.line for p in problems] == [4, 5, 7, 8]
    assert "unknown parameter" in problems[0].reason
    assert "out of range" in problems[1].reason
    assert "not a number" in problems[2].reason
    assert "NAME VALUE" in problems[3].reason
    assert reg.get("SMC_ETA") == 0.2
    assert reg.get("LOOP_DIV") == 4
    assert reg.get("DEPTH_MAX") == 60.0 and reg.get("TANK_ENABLE") == 1


def test_save_then_load(tmp_path) -> None:
    reg = _registry()
    reg.set("SMC_ETA", 1 / 3)
    reg.set("FS_ACTION", 4)
    path = tmp_path / "out.parm"
    reg.save(path)
    fresh = _registry()
    assert fresh.load(path) == []
    assert fresh.get("SMC_ETA") == 1 / 3 and fresh.get("FS_ACTION") == 4
    with pytest.raises(ParameterError, match="not found"):
        fresh.load(tmp_path / "missing.parm")
