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
    ("kwargs", "message"),
    [
        (dict(name="smc_eta", default=0.0, minimum=0.0, maximum=1.0), "must be 1-16 char"),
        (dict(name="A" * 17, default=0.0, minimum=0.0, maximum=1.0), "must be 1-16 char"),
        (dict(name="", default=0.0, minimum=0.0, maximum=1.0), "must be 1-16 char"),
        (dict(name="X", default=0.0, minimum=2.0, maximum=1.0), "^X: minimum 2.0 > maximum"),
        (dict(name="X", default=5.0, minimum=0.0, maximum=1.0), "^X: default 5 is out of range"),
        (dict(name="X", default=math.nan, minimum=0.0, maximum=1.0), "^X: default and range"),
        (dict(name="X", default=0.5, minimum=0, maximum=1, kind="int"), "not an integer"),
        (dict(name="X", default=0, minimum=0, maximum=2, kind="bool"), "^X: a bool parameter"),
        (dict(name="X", default=0, minimum=0, maximum=2, kind="enum"), "^X: an enum parameter"),
        (
            dict(name="X", default=2, minimum=0, maximum=2, kind="enum", choices={0: "a", 1: "b"}),
            "^X: default 2 is not one of: 0 a, 1 b$",
        ),
        (dict(name="X", default=0, minimum=0, maximum=2, choices={0: "a"}), "^X: only enum"),
        (dict(name="X", default=0, minimum=0, maximum=2, kind="double"), "^X: kind 'double'"),
    ],
)
def test_bad_definitions_are_refused_saying_why(kwargs: dict, message: str) -> None:
    with pytest.raises(ParameterError, match=message):
        ParamSpec(**kwargs)


def test_a_one_value_range_is_a_definition() -> None:
    assert ParamSpec("FIXED", 3.0, 3.0, 3.0).refusal(3.0) is None


def test_an_enum_keeps_its_own_copy_of_the_choices() -> None:
    given_choices = {0: "off", 1: "on"}
    spec = ParamSpec("MODE", 0, 0, 2, kind="enum", choices=given_choices)
    given_choices[2] = "later"
    assert spec.choices == {0: "off", 1: "on"} and type(spec.choices) is dict
    assert spec.refusal(2) == "2 is not one of: 0 off, 1 on"


def test_a_bool_is_not_a_number_for_any_kind() -> None:
    for spec in _registry():
        assert spec.refusal(True) == "True is not a number", spec.name


def test_lookups_by_name_and_index() -> None:
    reg = _registry()
    assert reg.spec("DEPTH_MAX").maximum == 300.0
    assert reg.by_index(2).name == "LOOP_DIV"
    with pytest.raises(ParameterError, match=r"^parameter index 5 outside 0\.\.4$"):
        reg.by_index(5)


def test_a_refused_set_says_so_exactly() -> None:
    reg = _registry()
    unknown = reg.set("NOPE", 1.0)
    assert unknown.accepted is False and unknown.value_now is None
    refused = reg.set("DEPTH_MAX", 999.0)
    assert refused.accepted is False and refused.value_now == 60.0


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
    assert result.accepted is False and "unstable above 5" in result.reason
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
        "FS_ACTION 4 # the last line # still applied\n"
    )
    reg = _registry()
    problems = reg.load(path)
    assert [p.line for p in problems] == [4, 5, 7, 8]
    assert [p.text for p in problems] == [
        "NOPE 1",
        "DEPTH_MAX 999",
        "TANK_ENABLE yes",
        "FS_ACTION 1 extra",
    ]
    assert "unknown parameter" in problems[0].reason
    assert "out of range" in problems[1].reason
    assert "not a number" in problems[2].reason
    assert problems[3].reason == "expected NAME VALUE"
    assert reg.get("FS_ACTION") == 4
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
