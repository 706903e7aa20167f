"""The runtime keeps the MAVLink mission in its file: loaded at start, rewritten at each
upload and clear, and a file that is bad or cannot be written loses nothing."""

from __future__ import annotations

import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from autopilot.mission_store import MissionCommand, format_wpl, home_command
from autopilot.runtime import AutopilotProcessConfig, AutopilotRuntime, config_from_mapping
from hil.can_transport import CanConfig
from hil.mavlink import UdpLinkConfig, mavlink

REL = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
PLAN = (
    home_command(),
    MissionCommand(mavlink.MAV_CMD_NAV_WAYPOINT, REL, z=-3.0),
    MissionCommand(mavlink.MAV_CMD_NAV_LOITER_TIME, REL, 4.0, z=-3.0),
)


Maker = Callable[[Path | None], AutopilotRuntime]


def config(mission_file: Path | None) -> AutopilotProcessConfig:
    return AutopilotProcessConfig(
        can=CanConfig(interface="virtual", channel=f"ms-{uuid.uuid4()}"),
        sensor_link=UdpLinkConfig(role="udpin", port=0),
        gcs_link=UdpLinkConfig(role="udpout", port=9),
        mission_file=None if mission_file is None else str(mission_file),
    )


@pytest.fixture
def runtime_at() -> Iterator[Callable[[Path | None], AutopilotRuntime]]:
    made: list[AutopilotRuntime] = []

    def make(path: Path | None) -> AutopilotRuntime:
        rt = AutopilotRuntime(config(path))
        made.append(rt)
        return rt

    yield make
    for rt in made:
        rt.close()


def test_the_mission_is_kept_across_a_restart(tmp_path: Path, runtime_at: Maker) -> None:
    path = tmp_path / "m.waypoints"
    first = runtime_at(path)
    assert first.mission_items() == ()
    assert first.replace_mission(PLAN)
    second = runtime_at(path)
    assert second.mission_items() == PLAN
    assert (mavlink.MAV_SEVERITY_INFO, "Mission of 2 items loaded") in second.pop_events()
    assert second.clear_mission()
    assert runtime_at(path).mission_items() == ()


def test_a_bad_file_is_reported_and_left_as_it_is(tmp_path: Path, runtime_at: Maker) -> None:
    path = tmp_path / "m.waypoints"
    text = format_wpl((home_command(), MissionCommand(mavlink.MAV_CMD_NAV_TAKEOFF)))
    path.write_text(text)
    rt = runtime_at(path)
    assert rt.mission_items() == ()
    warnings = [t for s, t in rt.pop_events() if s == mavlink.MAV_SEVERITY_WARNING]
    assert len(warnings) == 1 and "Mission file not loaded" in warnings[0]
    assert "item 1: UNSUPPORTED" in warnings[0]
    assert path.read_text() == text


def test_a_mission_that_cannot_be_written_is_refused(tmp_path: Path, runtime_at: Maker) -> None:
    rt = runtime_at(tmp_path / "no-such-dir" / "m.waypoints")
    assert not rt.replace_mission(PLAN)
    assert rt.mission_items() == ()
    assert any("Mission not saved" in t for _, t in rt.pop_events())


def test_without_a_file_the_mission_lives_in_memory(runtime_at: Maker) -> None:
    rt = runtime_at(None)
    assert rt.replace_mission(PLAN)
    assert rt.mission_items() == PLAN
    assert rt.status_report()["mission"] == {"items": 2, "current": 0, "state": "stopped"}


def test_mission_keys_in_the_toml_table(tmp_path: Path) -> None:
    cfg = config_from_mapping(
        {"mission_file": str(tmp_path / "m.txt"), "mission_protocol": {"max_items": 50}}
    )
    assert cfg.mission_file == str(tmp_path / "m.txt")
    assert cfg.mission_protocol.max_items == 50
    with pytest.raises(Exception, match="max_item"):
        config_from_mapping({"mission_protocol": {"max_item": 50}})
