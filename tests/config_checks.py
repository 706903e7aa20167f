"""Checks shared by the configuration tests of several modules."""

from __future__ import annotations

from typing import Any

import pytest

from hil.config import ConfigError, from_mapping


def assert_field_rejected(config_type: type[Any], field: str, value: object) -> None:
    """``value`` for ``field`` is refused both ways in, with the field named: by the
    dataclass (ValueError) and by the TOML loader (ConfigError)."""
    with pytest.raises(ValueError, match=field):
        config_type(**{field: value})
    with pytest.raises(ConfigError, match=field):
        from_mapping(config_type, {field: value})
