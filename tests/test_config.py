"""TOML configuration into dataclasses, with errors that name the key."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import pytest

from hil.config import ConfigError, from_mapping, load_toml


@dataclass(frozen=True)
class Inner:
    gain: float = 1.0
    poles: tuple[float, ...] = (-1.0, -2.0)


@dataclass(frozen=True)
class Outer:
    name: str = "x"
    rate_hz: int = 50
    kind: Literal["sat", "sign"] = "sat"
    limit: float | None = None
    enabled: bool = True
    inner: Inner = field(default_factory=Inner)


def test_defaults_and_nested() -> None:
    cfg = from_mapping(Outer, {"inner": {"gain": 3, "poles": [-4, -5.5]}, "limit": 2})
    assert cfg.inner == Inner(gain=3.0, poles=(-4.0, -5.5))
    assert cfg.limit == 2.0 and isinstance(cfg.limit, float)
    assert cfg.rate_hz == 50


def test_unknown_key_is_named() -> None:
    with pytest.raises(ConfigError, match=r"inner: unknown key\(s\) \['gian'\]"):
        from_mapping(Outer, {"inner": {"gian": 3}})


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"rate_hz": 2.5}, "rate_hz: expected an integer"),
        ({"rate_hz": True}, "rate_hz: expected an integer"),
        ({"kind": "tanh"}, "kind: 'tanh' is not one of"),
        ({"inner": {"gain": "high"}}, "inner.gain: expected a number"),
        ({"enabled": 1}, "enabled: expected true or false"),
        ({"inner": 3}, "inner: expected a table"),
    ],
)
def test_type_errors(data: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        from_mapping(Outer, data)


def test_load_toml(tmp_path: Path) -> None:
    p = tmp_path / "c.toml"
    p.write_text('name = "dive"\n[inner]\ngain = 2.5\n')
    assert from_mapping(Outer, load_toml(p)).inner.gain == 2.5
    with pytest.raises(ConfigError, match="not found"):
        load_toml(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("name = \n")
    with pytest.raises(ConfigError, match="invalid TOML"):
        load_toml(bad)
