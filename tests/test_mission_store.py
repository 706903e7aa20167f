"""The mission's items and its QGC WPL 110 file, read back by pymavlink's MAVWPLoader (the
loader MAVProxy's ``wp load`` uses) and from files it writes."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from pymavlink import mavwp

from autopilot.mission_store import (
    E7,
    MissionCommand,
    MissionFile,
    MissionFileError,
    check_command,
    format_wpl,
    home_command,
    parse_wpl,
)
from hil.mavlink import mavlink

REL = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT
MISSION = (
    home_command(),
    MissionCommand(mavlink.MAV_CMD_NAV_WAYPOINT, REL, 0.0, x=int(43.5 * E7), y=-7 * E7, z=-3.0),
    MissionCommand(mavlink.MAV_CMD_NAV_LOITER_TIME, REL, 12.5, z=-3.0),
    MissionCommand(mavlink.MAV_CMD_NAV_WAYPOINT, REL, 2.0, param4=math.nan, z=-0.6096000075340271),
    MissionCommand(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, mavlink.MAV_FRAME_MISSION),
)


def same(a: tuple[MissionCommand, ...], b: tuple[MissionCommand, ...]) -> bool:
    """Equal, NaN equal to NaN."""
    return repr(a) == repr(b)


def test_file_round_trip_is_exact(tmp_path: Path) -> None:
    f = MissionFile(tmp_path / "mission.waypoints")
    assert f.load() == ()  # no file yet: no mission
    f.save(MISSION)
    assert same(f.load(), MISSION)
    assert f.path.read_text().startswith("QGC WPL 110\n")
    assert not list(tmp_path.glob("*.tmp"))


def test_mavproxy_loader_reads_our_file(tmp_path: Path) -> None:
    path = tmp_path / "m.txt"
    path.write_text(format_wpl(MISSION))
    loader = mavwp.MAVWPLoader()
    assert loader.load(str(path)) == len(MISSION)
    wp = loader.wp(1)
    assert (wp.command, wp.frame, wp.x, wp.y, wp.z) == (16, REL, 43.5, -7.0, -3.0)
    assert loader.wp(2).param1 == 12.5
    assert math.isnan(loader.wp(3).param4)


def test_we_read_a_file_mavproxy_saved(tmp_path: Path) -> None:
    loader = mavwp.MAVWPLoader()
    for seq, (z, cmd) in enumerate([(0.0, 16), (-2.0, 16), (-2.0, 19), (0.0, 20)]):
        frame = mavlink.MAV_FRAME_GLOBAL if seq == 0 else REL
        loader.add(
            mavlink.MAVLink_mission_item_message(
                1, 1, seq, frame, cmd, 0, 1, 5.0 if cmd == 19 else 0.0, 0, 0, 0, 0.0, 0.0, z
            )
        )
    path = tmp_path / "saved.txt"
    loader.save(str(path))
    items = parse_wpl(path.read_text())
    assert [(c.command, c.frame, c.z, c.param1) for c in items] == [
        (16, mavlink.MAV_FRAME_GLOBAL, 0.0, 0.0),
        (16, REL, -2.0, 0.0),
        (19, REL, -2.0, 5.0),
        (20, REL, 0.0, 0.0),
    ]


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("", "line 1: expected 'QGC WPL 110'"),
        ("QGC WPL 100\n", "line 1"),
        ("QGC WPL 110\n0\t0\t3\t16\n", "line 2: expected 12 fields, got 4"),
        ("QGC WPL 110\n1\t0\t3\t16\t0\t0\t0\t0\t0\t0\t-1\t1\n", "item 1 where 0"),
        ("QGC WPL 110\n0\t0\t3\tsixteen\t0\t0\t0\t0\t0\t0\t-1\t1\n", "line 2"),
        ("QGC WPL 110\n0\t0\t3\t16\t0\t0\t0\t0\t95\t0\t-1\t1\n", "latitude 95"),
    ],
)
def test_malformed_files_name_the_line(text: str, match: str) -> None:
    with pytest.raises(MissionFileError, match=match):
        parse_wpl(text)


def test_a_file_with_an_item_we_cannot_fly_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "bad.txt"
    path.write_text(format_wpl((home_command(), MissionCommand(mavlink.MAV_CMD_NAV_TAKEOFF))))
    with pytest.raises(MissionFileError, match="item 1: UNSUPPORTED"):
        MissionFile(path).load()


def test_unreadable_file_is_a_clear_error(tmp_path: Path) -> None:
    (tmp_path / "dir").mkdir()
    with pytest.raises(MissionFileError, match="dir"):
        MissionFile(tmp_path / "dir").load()


def test_item_0_is_home_whatever_it_holds() -> None:
    odd = MissionCommand(mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_FRAME_GLOBAL, z=584.0)
    assert check_command(0, odd)[0] == mavlink.MAV_MISSION_ACCEPTED
    assert check_command(1, odd)[0] == mavlink.MAV_MISSION_UNSUPPORTED


def test_depth_and_hold_of_each_item() -> None:
    wp, loiter, unlim, land, rtl = (
        MissionCommand(mavlink.MAV_CMD_NAV_WAYPOINT, REL, 3.0, z=-2.0),
        MissionCommand(mavlink.MAV_CMD_NAV_LOITER_TIME, REL, 7.0, z=0.0),
        MissionCommand(mavlink.MAV_CMD_NAV_LOITER_UNLIM, REL, z=-4.0),
        MissionCommand(mavlink.MAV_CMD_NAV_LAND, REL, z=-9.0),
        MissionCommand(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH),
    )
    assert (wp.depth_m, wp.hold_s) == (2.0, 3.0)
    assert (loiter.depth_m, loiter.hold_s) == (None, 7.0)  # alt 0: the depth where it starts
    assert (unlim.depth_m, unlim.hold_s) == (4.0, None)
    assert (land.depth_m, rtl.depth_m) == (0.0, 0.0)  # both surface
    assert (wp.label, rtl.label) == ("WAYPOINT", "RETURN_TO_LAUNCH")
