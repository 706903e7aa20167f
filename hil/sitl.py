"""Software in the loop for ground stations: ``python -m hil sitl [SCENARIO] [--gcs URL ...]``.

The hub, the autopilot and the plant as ``hil run --realtime`` starts them, on the
wall clock, running until stopped (SIGINT, SIGTERM, SIGHUP): the scenario's sea,
faults, vehicle and ground-station actions apply, its duration does not end the run.
The vehicle starts as the scenario says; the default scenario (``DEFAULT_SCENARIO``)
starts it disarmed in MANUAL, as ArduSub's SITL does. Without ``--gcs`` the vehicle
sends to ``udpout:127.0.0.1:14550``, where QGroundControl and MAVProxy listen; each
``--gcs`` endpoint (any number; ``hil.gcs_endpoints``) sees the same vehicle at
once and gets the answers to its own requests (``autopilot.gcs_link.GcsLink``), and
the runner's own logging ground station (gcs.tlog) stays.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Final

from hil.config import ConfigError
from hil.gcs_endpoints import DEFAULT_GCS_URL, EndpointUrl, parse_urls
from hil.scenario import load_scenario

REPO: Final = Path(__file__).resolve().parent.parent
SCENARIOS: Final = REPO / "scenarios"
DEFAULT_SCENARIO: Final = SCENARIOS / "sitl.toml"


def gcs_endpoints(urls: list[str] | None, default: tuple[str, ...] = ()) -> tuple[EndpointUrl, ...]:
    """The ``--gcs`` endpoints (``default`` when none is given), checked."""
    try:
        return parse_urls(urls or default)
    except ValueError as exc:
        raise ConfigError(f"--gcs: {exc}") from exc


def sitl_endpoints(urls: list[str] | None) -> tuple[EndpointUrl, ...]:
    """``hil sitl``'s endpoints: the ``--gcs`` ones, or udpout 127.0.0.1:14550."""
    return gcs_endpoints(urls, (DEFAULT_GCS_URL,))


@dataclass(frozen=True)
class ScenarioEntry:
    path: Path
    name: str
    description: str


def list_scenarios(folder: Path = SCENARIOS) -> list[ScenarioEntry]:
    """The scenario files in ``folder`` (sorted by file name); a file that does not load
    is listed with its error as description."""
    entries = []
    for path in sorted(folder.glob("*.toml")):
        try:
            scenario = load_scenario(path)
        except ConfigError as exc:
            entries.append(ScenarioEntry(path, path.stem, f"(cannot load: {exc})"))
        else:
            entries.append(ScenarioEntry(path, scenario.name, scenario.description))
    return entries


def _shown(path: Path) -> str:
    """``path`` relative to the working directory when it is under it."""
    try:
        return str(path.relative_to(Path.cwd()))
    except ValueError:
        return str(path)


def print_scenarios(entries: list[ScenarioEntry], stream: IO[str] | None = None) -> None:
    """One line per scenario: its file, then its description (to stdout by default)."""
    stream = sys.stdout if stream is None else stream
    shown = [_shown(e.path) for e in entries]
    width = max((len(s) for s in shown), default=0)
    for e, s in zip(entries, shown, strict=True):
        stream.write(f"{s:<{width}}  {e.description or e.name}\n")
    stream.flush()
