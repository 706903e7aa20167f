"""The mission protocol state machine with fake messages: real pymavlink packets from a
ground station's encoder, decoded as the vehicle receives them, and the replies it sends."""

from __future__ import annotations

import math
from typing import Any

import pytest

from autopilot.mission_protocol import MissionProtocol, MissionProtocolConfig, Output
from autopilot.mission_store import MissionCommand, home_command
from autopilot.modes import MissionRunner
from hil.mavlink import mavlink

GCS = (255, 190)
OTHER = (254, 1)
VEHICLE = (1, 1)
REL = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
WP = mavlink.MAV_CMD_NAV_WAYPOINT
LOITER_TIME = mavlink.MAV_CMD_NAV_LOITER_TIME
FENCE = mavlink.MAV_MISSION_TYPE_FENCE
RALLY = mavlink.MAV_MISSION_TYPE_RALLY


def wire(build: str, *args: Any, src: tuple[int, int] = GCS) -> Any:
    """A message as the vehicle receives it from ``src`` (packed, then decoded)."""
    mav = mavlink.MAVLink(None, *src)
    msg = getattr(mav, f"{build}_encode")(*args)
    return mavlink.MAVLink(None).decode(bytearray(msg.pack(mav)))


def item_int(seq: int, z: float, command: int = WP, frame: int = REL, p1: float = 0.0, **kw: Any):
    src = kw.pop("src", GCS)
    mission_type = kw.pop("mission_type", 0)
    return wire(
        "mission_item_int",
        *VEHICLE,
        seq,
        frame,
        command,
        0,
        1,
        p1,
        kw.get("p2", 0.0),
        0.0,
        kw.get("p4", 0.0),
        kw.get("x", 0),
        kw.get("y", 0),
        z,
        mission_type,
        src=src,
    )


class Host:
    """The vehicle's side: a real MissionRunner, and a store that can fail."""

    def __init__(self) -> None:
        self.runner = MissionRunner()
        self.auto = False
        self.keep_fails = False

    def mission_items(self) -> tuple[MissionCommand, ...]:
        return self.runner.items

    def replace_mission(self, items: tuple[MissionCommand, ...]) -> bool:
        if self.keep_fails:
            return False
        self.runner.load(items)
        return True

    def clear_mission(self) -> bool:
        return self.runner.clear()

    def set_current_item(self, seq: int) -> bool:
        return self.runner.set_current(seq)

    def mission_current(self) -> tuple[int, int, int]:
        return self.runner.current, self.runner.mission_state, int(self.auto)

    def pop_reached(self) -> list[int]:
        return self.runner.pop_reached()


@pytest.fixture
def host() -> Host:
    return Host()


@pytest.fixture
def proto(host: Host) -> MissionProtocol:
    return MissionProtocol(mavlink.MAVLink(None, *VEHICLE), host)


def sent(out: Output) -> list[Any]:
    """Everything ``out`` sends: the replies, then what goes to every link."""
    return [*out.messages, *out.broadcast]


def types(out: Output) -> list[str]:
    return [m.get_type() for m in sent(out)]


def only(out: Output, kind: str) -> Any:
    found = [m for m in sent(out) if m.get_type() == kind]
    assert len(found) == 1, types(out)
    return found[0]


def ack(out: Output) -> int:
    return int(only(out, "MISSION_ACK").type)


MISSION = [(0, 0.0, WP, 0.0), (1, -3.0, WP, 0.0), (2, -3.0, LOITER_TIME, 5.0), (3, -4.5, WP, 2.0)]


def upload(proto: MissionProtocol, t: float = 0.0) -> Output:
    out = proto.handle(wire("mission_count", *VEHICLE, len(MISSION), 0), t)
    for seq, z, command, p1 in MISSION:
        req = only(out, "MISSION_REQUEST_INT")
        assert (req.seq, req.target_system, req.target_component) == (seq, *GCS)
        out = proto.handle(item_int(seq, z, command, p1=p1), t)
    return out


def test_upload_requests_each_item_and_acks(proto: MissionProtocol, host: Host) -> None:
    out = upload(proto)
    assert ack(out) == mavlink.MAV_MISSION_ACCEPTED
    assert (mavlink.MAV_SEVERITY_INFO, "Flight plan received") in out.texts
    items = host.runner.items
    assert len(items) == 4 and items[0] == home_command()
    assert [(c.command, c.z, c.param1) for c in items[1:]] == [
        (WP, -3.0, 0.0),
        (LOITER_TIME, -3.0, 5.0),
        (WP, -4.5, 2.0),
    ]
    assert not proto.uploading


def test_download_returns_the_mission_with_home_at_0(proto: MissionProtocol) -> None:
    upload(proto)
    count = only(proto.handle(wire("mission_request_list", *VEHICLE, 0), 1.0), "MISSION_COUNT")
    assert (count.count, count.target_system, count.target_component) == (4, *GCS)
    got = []
    for seq in range(count.count):
        out = proto.handle(wire("mission_request_int", *VEHICLE, seq, 0), 1.0)
        got.append(only(out, "MISSION_ITEM_INT"))
    assert got[0].frame == mavlink.MAV_FRAME_GLOBAL and got[0].z == 0.0
    assert [(m.seq, m.frame, m.command, m.z, m.param1) for m in got[1:]] == [
        (1, REL, WP, -3.0, 0.0),
        (2, REL, LOITER_TIME, -3.0, 5.0),
        (3, REL, WP, -4.5, 2.0),
    ]
    # The old MISSION_REQUEST gets a MISSION_ITEM (floats, degrees).
    legacy = only(proto.handle(wire("mission_request", *VEHICLE, 3, 0), 1.0), "MISSION_ITEM")
    assert (legacy.seq, legacy.command, legacy.z) == (3, WP, -4.5)


def test_no_mission_counts_zero_and_item_0_is_still_home(proto: MissionProtocol) -> None:
    out = proto.handle(wire("mission_request_list", *VEHICLE, 0), 0.0)
    assert only(out, "MISSION_COUNT").count == 0
    home = only(proto.handle(wire("mission_request_int", *VEHICLE, 0, 0), 0.0), "MISSION_ITEM_INT")
    assert (home.command, home.frame) == (WP, mavlink.MAV_FRAME_GLOBAL)


def test_request_beyond_the_mission_gets_the_count_and_an_error(proto: MissionProtocol) -> None:
    upload(proto)
    out = proto.handle(wire("mission_request_int", *VEHICLE, 9, 0), 0.0)
    assert types(out) == ["MISSION_COUNT", "MISSION_ACK"]
    assert out.messages[0].count == 4
    assert ack(out) == mavlink.MAV_MISSION_ERROR


def test_out_of_sequence_item_is_refused_and_the_upload_goes_on(proto: MissionProtocol) -> None:
    proto.handle(wire("mission_count", *VEHICLE, 2, 0), 0.0)
    out = proto.handle(item_int(1, -3.0), 0.1)
    assert ack(out) == mavlink.MAV_MISSION_INVALID_SEQUENCE
    assert proto.uploading
    out = proto.handle(item_int(0, 0.0), 0.2)
    assert only(out, "MISSION_REQUEST_INT").seq == 1
    assert ack(proto.handle(item_int(1, -3.0), 0.3)) == mavlink.MAV_MISSION_ACCEPTED


@pytest.mark.parametrize(
    ("item", "result"),
    [
        (dict(z=-3.0, command=mavlink.MAV_CMD_NAV_TAKEOFF), mavlink.MAV_MISSION_UNSUPPORTED),
        (dict(z=-3.0, command=mavlink.MAV_CMD_DO_SET_SERVO), mavlink.MAV_MISSION_UNSUPPORTED),
        (dict(z=-3.0, frame=mavlink.MAV_FRAME_LOCAL_NED), mavlink.MAV_MISSION_UNSUPPORTED_FRAME),
        (dict(z=-3.0, frame=mavlink.MAV_FRAME_GLOBAL_INT), mavlink.MAV_MISSION_UNSUPPORTED_FRAME),
        (dict(z=2.0), mavlink.MAV_MISSION_INVALID_PARAM7),
        (dict(z=math.nan), mavlink.MAV_MISSION_INVALID_PARAM7),
        (dict(z=-3.0, p1=math.inf), mavlink.MAV_MISSION_INVALID_PARAM1),
        (dict(z=-3.0, p1=-1.0), mavlink.MAV_MISSION_INVALID_PARAM1),
        (dict(z=-3.0, p1=70000.0, command=LOITER_TIME), mavlink.MAV_MISSION_INVALID_PARAM1),
        (dict(z=-3.0, p2=math.nan), mavlink.MAV_MISSION_INVALID_PARAM2),
    ],
)
def test_items_this_vehicle_cannot_fly_end_the_upload(
    proto: MissionProtocol, host: Host, item: dict[str, Any], result: int
) -> None:
    upload(proto)
    before = host.runner.items
    proto.handle(wire("mission_count", *VEHICLE, 2, 0), 0.0)
    proto.handle(item_int(0, 0.0), 0.0)
    out = proto.handle(item_int(1, **item), 0.0)
    assert ack(out) == result
    assert out.texts and out.texts[0][0] == mavlink.MAV_SEVERITY_WARNING
    assert not proto.uploading
    assert host.runner.items == before  # a failed upload loses nothing


def test_nan_param4_of_a_waypoint_is_accepted(proto: MissionProtocol) -> None:
    proto.handle(wire("mission_count", *VEHICLE, 2, 0), 0.0)
    proto.handle(item_int(0, 0.0), 0.0)
    assert ack(proto.handle(item_int(1, -2.0, p4=math.nan), 0.0)) == mavlink.MAV_MISSION_ACCEPTED


def test_too_many_items_is_no_space(host: Host) -> None:
    proto = MissionProtocol(
        mavlink.MAVLink(None, *VEHICLE), host, MissionProtocolConfig(max_items=5)
    )
    out = proto.handle(wire("mission_count", *VEHICLE, 6, 0), 0.0)
    assert ack(out) == mavlink.MAV_MISSION_NO_SPACE
    assert out.texts == [(mavlink.MAV_SEVERITY_WARNING, "Only 5 items are supported")]
    assert not proto.uploading


def test_another_station_is_denied_during_an_upload(proto: MissionProtocol) -> None:
    proto.handle(wire("mission_count", *VEHICLE, 3, 0), 0.0)
    assert ack(proto.handle(wire("mission_count", *VEHICLE, 2, 0, src=OTHER), 0.1)) == (
        mavlink.MAV_MISSION_DENIED
    )
    assert ack(proto.handle(item_int(0, 0.0, src=OTHER), 0.1)) == mavlink.MAV_MISSION_DENIED
    # Downloads wait for the upload to end.
    assert ack(proto.handle(wire("mission_request_list", *VEHICLE, 0), 0.1)) == (
        mavlink.MAV_MISSION_DENIED
    )
    assert ack(proto.handle(wire("mission_request_int", *VEHICLE, 0, 0), 0.1)) == (
        mavlink.MAV_MISSION_DENIED
    )
    assert ack(proto.handle(wire("mission_clear_all", *VEHICLE, 0), 0.1)) == (
        mavlink.MAV_MISSION_ERROR
    )
    # The uploading station may start again with a new count.
    out = proto.handle(wire("mission_count", *VEHICLE, 2, 0), 0.2)
    assert only(out, "MISSION_REQUEST_INT").seq == 0


def test_item_with_no_upload_is_an_error(proto: MissionProtocol) -> None:
    assert ack(proto.handle(item_int(0, 0.0), 0.0)) == mavlink.MAV_MISSION_ERROR


def test_silence_retries_the_request_then_cancels(proto: MissionProtocol) -> None:
    proto.handle(wire("mission_count", *VEHICLE, 3, 0), 0.0)
    proto.handle(item_int(0, 0.0), 0.0)
    assert "MISSION_REQUEST_INT" not in types(proto.update(0.5))
    retries = [t for t in (1.1, 2.2, 3.3) if "MISSION_REQUEST_INT" in types(proto.update(t))]
    assert retries == [1.1, 2.2, 3.3]
    out = proto.update(8.1)
    assert ack(out) == mavlink.MAV_MISSION_OPERATION_CANCELLED
    assert (mavlink.MAV_SEVERITY_WARNING, "Mission upload timeout") in out.texts
    assert not proto.uploading
    assert ack(proto.handle(item_int(1, -3.0), 8.2)) == mavlink.MAV_MISSION_ERROR


def test_count_zero_clears(proto: MissionProtocol, host: Host) -> None:
    upload(proto)
    assert ack(proto.handle(wire("mission_count", *VEHICLE, 0, 0), 1.0)) == (
        mavlink.MAV_MISSION_ACCEPTED
    )
    assert host.runner.items == ()


def test_clear_all_accepted_and_refused_while_running(proto: MissionProtocol, host: Host) -> None:
    upload(proto)
    host.runner.start_or_resume()
    assert ack(proto.handle(wire("mission_clear_all", *VEHICLE, 0), 0.0)) == (
        mavlink.MAV_MISSION_ERROR
    )
    host.runner.stop()
    assert ack(proto.handle(wire("mission_clear_all", *VEHICLE, 0), 0.0)) == (
        mavlink.MAV_MISSION_ACCEPTED
    )
    assert (
        only(proto.handle(wire("mission_request_list", *VEHICLE, 0), 0.0), "MISSION_COUNT").count
        == 0
    )


def test_a_mission_that_cannot_be_kept_is_an_error(proto: MissionProtocol, host: Host) -> None:
    host.keep_fails = True
    assert ack(upload(proto)) == mavlink.MAV_MISSION_ERROR
    assert host.runner.items == ()


@pytest.mark.parametrize("kind", [FENCE, RALLY, mavlink.MAV_MISSION_TYPE_ALL])
def test_other_mission_types_are_unsupported(proto: MissionProtocol, kind: int) -> None:
    for msg in (
        wire("mission_count", *VEHICLE, 2, kind),
        wire("mission_request_list", *VEHICLE, kind),
        wire("mission_clear_all", *VEHICLE, kind),
        item_int(0, 0.0, mission_type=kind),
    ):
        out = proto.handle(msg, 0.0)
        assert ack(out) == mavlink.MAV_MISSION_UNSUPPORTED
        assert only(out, "MISSION_ACK").mission_type == kind
    assert proto.handle(wire("mission_request_int", *VEHICLE, 0, kind), 0.0).messages == []
    assert not proto.uploading


def test_set_current_answers_with_the_requested_seq(proto: MissionProtocol, host: Host) -> None:
    upload(proto)
    out = proto.handle(wire("mission_set_current", *VEHICLE, 2), 0.0)
    assert only(out, "MISSION_CURRENT").seq == 2
    assert host.runner.current == 2
    out = proto.handle(wire("mission_set_current", *VEHICLE, 0), 0.0)
    assert only(out, "MISSION_CURRENT").seq == 0  # as asked, though item 1 is current
    assert host.runner.current == 1
    assert proto.handle(wire("mission_set_current", *VEHICLE, 4), 0.0).messages == []


def test_mission_current_on_a_change_and_item_reached(proto: MissionProtocol, host: Host) -> None:
    """MISSION_CURRENT goes to every link when the current item changes; its stream is
    each link's (``current_msg``, autopilot.gcs_link: tests/test_gcs_routing.py)."""
    upload(proto)
    first = only(proto.update(0.0), "MISSION_CURRENT")
    assert (first.seq, first.total, first.mission_state, first.mission_mode) == (
        0,
        3,
        mavlink.MISSION_STATE_NOT_STARTED,
        0,
    )
    assert "MISSION_CURRENT" not in types(proto.update(1.0))  # unchanged
    streamed = proto.current_msg()
    assert (streamed.seq, streamed.total, streamed.mission_state) == (
        first.seq,
        3,
        first.mission_state,
    )
    host.auto = True
    host.runner.start_or_resume()
    host.runner.step(1.1, 9.8)  # item 1 (3 m = 9.84 ft) reached at once: it completes
    out = proto.update(1.2)
    assert only(out, "MISSION_ITEM_REACHED").seq == 1
    current = only(out, "MISSION_CURRENT")  # at once: the current item changed
    assert (current.seq, current.mission_state, current.mission_mode) == (
        2,
        mavlink.MISSION_STATE_ACTIVE,
        1,
    )


def test_the_set_current_command(proto: MissionProtocol, host: Host) -> None:
    assert proto.set_current(1) is None  # no mission: MAV_RESULT_FAILED
    upload(proto)
    current = proto.set_current(3)
    assert current is not None and current.seq == 3
    assert host.runner.current == 3
    assert proto.set_current(4) is None
