"""A run's key: a hash of its full configuration and of the code that computes it.

``--resume`` skips a run whose key is already in the store, so the key changes with
anything that could change the run's row: how it is flown (in process or over the HIL
processes), the resolved scenario (its ``[run]``,
``[plant]`` and ``[autopilot]`` tables and ground-station actions) and the code
version (the package's version plus a hash of the sources of autopilot/, plant_sim/,
vehicles/, hil/ and tools/, which hold the simulation, the vehicle data and the metrics).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
from importlib import metadata
from pathlib import Path

from hil.scenario import Scenario

#: The packages whose sources make a run's row.
SOURCE_PACKAGES = ("autopilot", "plant_sim", "vehicles", "hil", "tools")
_ROOT = Path(__file__).resolve().parents[2]


@functools.cache
def code_version() -> str:
    """``<package version>+<first 12 hex of the sources' sha256>``."""
    try:
        version = metadata.version("subsmc-hil")
    except metadata.PackageNotFoundError:
        version = "0+unknown"
    h = hashlib.sha256()
    for package in SOURCE_PACKAGES:
        for path in sorted((_ROOT / package).rglob("*")):
            if path.suffix in (".py", ".toml", ".dbc") and "__pycache__" not in path.parts:
                h.update(path.relative_to(_ROOT).as_posix().encode())
                h.update(b"\0")
                h.update(path.read_bytes())
    return f"{version}+{h.hexdigest()[:12]}"


def scenario_config(scenario: Scenario) -> str:
    """The scenario's full configuration as canonical JSON (sorted keys)."""
    config = {
        "run": dataclasses.asdict(scenario.run),
        "plant": scenario.plant,
        "autopilot": scenario.autopilot,
        "gcs": [dataclasses.asdict(a) for a in scenario.gcs],
    }
    return json.dumps(config, sort_keys=True, separators=(",", ":"))


def run_key(scenario: Scenario, version: str, engine: str = "inprocess") -> str:
    """The run's key: 20 hex of sha256 over its engine, configuration and the code version."""
    text = f"{version}\n{engine}\n{scenario_config(scenario)}"
    return hashlib.sha256(text.encode()).hexdigest()[:20]
