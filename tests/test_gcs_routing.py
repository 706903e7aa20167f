"""Replies on the channel the request came on, in process: an ``EndpointGroup`` of two
fake ground-station endpoints (stations A and B) under a ``GcsLink`` with the mission
protocol. What ArduPilot answers on the requesting GCS_MAVLINK reaches only the
station that asked; what it sends to every link (heartbeats and streams, STATUSTEXT,
an accepted PARAM_SET's PARAM_VALUE, MISSION_CURRENT) reaches both, each station's
streams at the rates it asked for."""

from __future__ import annotations

import collections
from typing import Any

import pytest

from autopilot.gcs_link import GcsLink, named_values_of
from autopilot.mission_protocol import MissionProtocol
from hil.gcs_endpoints import EndpointGroup
from hil.mavlink import mavlink
from tests.test_gcs_link import FakeVehicle, _registry
from tests.test_mission_protocol import Host, item_int, wire

VEHICLE = (1, 1)
STATION_A = (255, 190)
STATION_B = (254, 190)


class FakeStation:
    """One group member: a queue of what its ground station sent, a list of what the
    vehicle sent it (each packed with its own sequence, as a real member does)."""

    def __init__(self) -> None:
        self.mav = mavlink.MAVLink(None, *VEHICLE)
        self.bad_packets = 0
        self.inbox: collections.deque[Any] = collections.deque()
        self.sent: list[Any] = []

    def send(self, msg: Any) -> bool:
        msg.pack(self.mav)
        self.sent.append(msg)
        return True

    def recv(self, timeout_s: float) -> Any:
        return self.inbox.popleft() if self.inbox else None

    def fileno(self) -> int:
        raise AssertionError("a zero-timeout recv never waits")

    def close(self) -> None:
        pass

    def types(self) -> list[str]:
        return [m.get_type() for m in self.sent]

    def take(self) -> list[Any]:
        sent, self.sent = self.sent, []
        return sent


class Rig:
    def __init__(self) -> None:
        self.a, self.b = FakeStation(), FakeStation()
        self.group = EndpointGroup([self.a, self.b])
        self.vehicle = FakeVehicle(_registry())
        self.host = Host()
        missions = MissionProtocol(self.group.mav, self.host)
        self.link = GcsLink(self.group, self.vehicle, missions=missions)
        self.now_s = 0.0

    def receive(self, station: FakeStation, msg: Any) -> None:
        """``msg`` from ``station``, handled; what that sent is cleared from both first."""
        self.a.take(), self.b.take()
        station.inbox.append(msg)
        assert self.link.receive(self.now_s) == 1


@pytest.fixture
def rig() -> Rig:
    return Rig()


def test_group_recv_records_the_member_a_message_came_from() -> None:
    a, b = FakeStation(), FakeStation()
    group = EndpointGroup([a, b])
    assert group.origin() is group  # nothing received yet: every member
    from_a = wire("heartbeat", 6, 8, 0, 0, 0, src=STATION_A)
    from_b = wire("heartbeat", 6, 8, 0, 0, 0, src=STATION_B)
    a.inbox.append(from_a)
    b.inbox.append(from_b)
    assert group.recv(0.0) is from_a and group.origin() is a
    assert group.recv(0.0) is from_b and group.origin() is b
    assert group.recv(0.0) is None and group.origin() is b  # the last message's member


def test_command_ack_and_reply_go_only_to_the_requesting_station(rig: Rig) -> None:
    request = mavlink.MAV_CMD_REQUEST_MESSAGE
    version = mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION
    for asking, other, src in ((rig.a, rig.b, STATION_A), (rig.b, rig.a, STATION_B)):
        msg = wire("command_long", *VEHICLE, request, 0, version, 0, 0, 0, 0, 0, 0, src=src)
        rig.receive(asking, msg)
        assert asking.types() == ["COMMAND_ACK", "AUTOPILOT_VERSION"]
        assert asking.sent[0].target_system == src[0]
        assert other.sent == []


def test_refused_command_text_reaches_every_station(rig: Rig) -> None:
    # The ACK to the asker, its reason as STATUSTEXT to all (ArduPilot's gcs().send_text).
    msg = wire("command_long", *VEHICLE, 400, 0, 7.0, 0, 0, 0, 0, 0, 0, src=STATION_A)
    rig.receive(rig.a, msg)
    ack, *texts = rig.a.sent
    assert ack.get_type() == "COMMAND_ACK" and ack.result == mavlink.MAV_RESULT_DENIED
    assert texts and {m.get_type() for m in texts} == {"STATUSTEXT"}
    assert [m.text for m in rig.b.sent] == [m.text for m in texts]


def test_accepted_param_set_reaches_every_station(rig: Rig) -> None:
    real32 = mavlink.MAV_PARAM_TYPE_REAL32
    rig.receive(rig.a, wire("param_set", *VEHICLE, b"SMC_ETA", 0.2, real32, src=STATION_A))
    for station in (rig.a, rig.b):
        (value,) = station.sent
        assert value.get_type() == "PARAM_VALUE" and value.param_id == "SMC_ETA"
        assert value.param_value == pytest.approx(0.2, rel=1e-6)


def test_refused_param_set_echo_goes_only_to_the_setter(rig: Rig) -> None:
    int32 = mavlink.MAV_PARAM_TYPE_INT32
    rig.receive(rig.a, wire("param_set", *VEHICLE, b"LOOP_DIV", 50.0, int32, src=STATION_A))
    assert rig.a.types() == ["PARAM_VALUE", "STATUSTEXT"]
    assert rig.a.sent[0].param_value == 2.0  # the value in force
    assert rig.b.types() == ["STATUSTEXT"]


def test_param_read_goes_only_to_the_reader(rig: Rig) -> None:
    rig.receive(rig.b, wire("param_request_read", *VEHICLE, b"", 1, src=STATION_B))
    assert [m.param_id for m in rig.b.sent] == ["LOOP_DIV"]
    assert rig.a.sent == []


def _param_values(station: FakeStation) -> list[int]:
    return [m.param_index for m in station.sent if m.get_type() == "PARAM_VALUE"]


def test_parameter_downloads_run_per_station(rig: Rig) -> None:
    count = rig.vehicle.params.count
    rig.receive(rig.a, wire("param_request_list", *VEHICLE, src=STATION_A))
    rig.link.send_due(rig.now_s)  # A's download has begun when B asks for its own
    rig.b.inbox.append(wire("param_request_list", *VEHICLE, src=STATION_B))
    rig.link.receive(rig.now_s)
    for _ in range(count):  # at least one parameter a tick: more ticks than parameters
        rig.now_s += 0.01
        rig.link.send_due(rig.now_s)
    # Each station gets the whole list once: B's request neither restarts nor joins A's.
    assert _param_values(rig.a) == list(range(count))
    assert _param_values(rig.b) == list(range(count))


def test_streams_reach_every_station(rig: Rig) -> None:
    rig.link.send_due(0.0)
    for station in (rig.a, rig.b):
        assert {"HEARTBEAT", "SYS_STATUS", "MISSION_CURRENT"} <= set(station.types())


def test_timesync_is_answered_to_the_asker(rig: Rig) -> None:
    rig.receive(rig.b, wire("timesync", 0, 12345, src=STATION_B))
    assert rig.b.types() == ["TIMESYNC"] and rig.b.sent[0].ts1 == 12345
    assert rig.a.sent == []


def test_mission_upload_talks_only_to_the_uploader(rig: Rig) -> None:
    rig.link.send_due(0.0)  # the first MISSION_CURRENT is out of the way
    rig.receive(rig.a, wire("mission_count", *VEHICLE, 2, 0, src=STATION_A))
    assert rig.a.types() == ["MISSION_REQUEST_INT"] and rig.b.sent == []
    # The retry after 1 s without the item goes to the uploader too.
    rig.a.take()
    rig.link.send_due(1.5)
    assert "MISSION_REQUEST_INT" in rig.a.types()
    assert "MISSION_REQUEST_INT" not in rig.b.types()
    rig.now_s = 1.6
    rig.receive(rig.a, item_int(0, 0.0, src=STATION_A))
    rig.receive(rig.a, item_int(1, -3.0, src=STATION_A))
    assert rig.a.types() == ["MISSION_ACK", "STATUSTEXT"]
    assert rig.a.sent[0].type == mavlink.MAV_MISSION_ACCEPTED
    assert rig.b.types() == ["STATUSTEXT"]  # "Flight plan received", to every station
    assert len(rig.host.mission_items()) == 2


def test_mission_upload_timeout_is_acknowledged_to_the_uploader(rig: Rig) -> None:
    rig.receive(rig.b, wire("mission_count", *VEHICLE, 2, 0, src=STATION_B))
    rig.a.take(), rig.b.take()
    rig.link.send_due(9.0)  # past the 8 s upload timeout
    assert "MISSION_ACK" in rig.b.types() and "MISSION_ACK" not in rig.a.types()
    cancelled = [m for m in rig.b.sent if m.get_type() == "MISSION_ACK"]
    assert cancelled[0].type == mavlink.MAV_MISSION_OPERATION_CANCELLED
    assert "STATUSTEXT" in rig.a.types()  # "Mission upload timeout", to every station


def test_mission_download_goes_only_to_the_downloader(rig: Rig) -> None:
    rig.receive(rig.b, wire("mission_request_list", *VEHICLE, 0, src=STATION_B))
    assert rig.b.types() == ["MISSION_COUNT"] and rig.a.sent == []
    rig.receive(rig.b, wire("mission_request_int", *VEHICLE, 0, 0, src=STATION_B))
    assert rig.b.types() == ["MISSION_ITEM_INT"] and rig.a.sent == []


def _interval_command(msg_id: int, interval_us: float, src: tuple[int, int]) -> Any:
    cmd = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
    return wire("command_long", *VEHICLE, cmd, 0, msg_id, interval_us, 0, 0, 0, 0, 0, src=src)


def _fly(rig: Rig, seconds: float, step_s: float = 0.01) -> None:
    """send_due every ``step_s`` for ``seconds``, both stations' logs cleared first."""
    rig.a.take(), rig.b.take()
    for k in range(round(seconds / step_s)):
        rig.link.send_due(rig.now_s + k * step_s)
    rig.now_s += seconds


def _count(station: FakeStation, type_: str) -> int:
    return station.types().count(type_)


def test_a_stations_message_interval_sets_only_its_own_stream(rig: Rig) -> None:
    """As each of ArduPilot's links keeps its own rates: A asks for ATTITUDE at 20 Hz and
    gets it; B keeps the default, and GET_MESSAGE_INTERVAL tells each its own."""
    attitude = mavlink.MAVLINK_MSG_ID_ATTITUDE
    default_s = rig.link.stream_interval_s(attitude, rig.b)
    assert default_s is not None and default_s > 0.05
    rig.receive(rig.a, _interval_command(attitude, 50_000, STATION_A))
    assert rig.a.sent[0].result == mavlink.MAV_RESULT_ACCEPTED and rig.b.sent == []
    assert rig.link.stream_interval_s(attitude, rig.a) == pytest.approx(0.05)
    assert rig.link.stream_interval_s(attitude, rig.b) == default_s
    _fly(rig, 2.0)
    assert _count(rig.a, "ATTITUDE") in range(39, 42)
    assert _count(rig.b, "ATTITUDE") in range(
        round(2.0 / default_s) - 1, round(2.0 / default_s) + 2
    )
    get = mavlink.MAV_CMD_GET_MESSAGE_INTERVAL
    for station, src, interval_us in (
        (rig.a, STATION_A, 50_000),
        (rig.b, STATION_B, round(default_s * 1e6)),
    ):
        ask = wire("command_long", *VEHICLE, get, 0, attitude, 0, 0, 0, 0, 0, 0, src=src)
        rig.receive(station, ask)
        (answer,) = [m for m in station.sent if m.get_type() == "MESSAGE_INTERVAL"]
        assert answer.interval_us == interval_us


def test_a_station_that_stops_its_streams_stops_no_one_elses(rig: Rig) -> None:
    """B turns every data stream off and its heartbeat too (as MAVProxy or a script
    can); A, a ground station watching the same vehicle, still gets all of them."""
    rig.link.send_due(0.0)  # the first MISSION_CURRENT, news to every station, is out of the way
    stop_all = wire(
        "request_data_stream", *VEHICLE, mavlink.MAV_DATA_STREAM_ALL, 0, 0, src=STATION_B
    )
    rig.receive(rig.b, stop_all)
    rig.receive(rig.b, _interval_command(mavlink.MAVLINK_MSG_ID_HEARTBEAT, -1, STATION_B))
    _fly(rig, 2.0)
    streams = {"HEARTBEAT", "ATTITUDE", "SYS_STATUS", "VFR_HUD", "MISSION_CURRENT"}
    assert streams <= set(rig.a.types())
    assert not streams & set(rig.b.types())


def test_mission_current_is_each_stations_stream_and_everyones_news(rig: Rig) -> None:
    """MISSION_CURRENT streams at the mission protocol's 1 Hz on each link (ArduSub's
    EXTENDED_STATUS) at the rate that link asked for; a change of the current item goes
    to every station at once."""
    current = mavlink.MAVLINK_MSG_ID_MISSION_CURRENT
    rig.link.send_due(0.0)  # the first MISSION_CURRENT, news to every station
    rig.receive(rig.b, _interval_command(current, 250_000, STATION_B))
    _fly(rig, 3.0)
    assert _count(rig.a, "MISSION_CURRENT") in (3, 4)
    assert _count(rig.b, "MISSION_CURRENT") in (12, 13)
    rig.receive(rig.a, wire("mission_count", *VEHICLE, 2, 0, src=STATION_A))
    rig.receive(rig.a, item_int(0, 0.0, src=STATION_A))
    rig.receive(rig.a, item_int(1, -3.0, src=STATION_A))
    assert rig.host.set_current_item(1)  # the mission's current item moves
    rig.a.take(), rig.b.take()
    rig.link.send_due(rig.now_s)  # no stream is due: the news alone
    for station in (rig.a, rig.b):
        assert [(m.seq, m.total) for m in station.sent if m.get_type() == "MISSION_CURRENT"] == [
            (1, 1)
        ]


def test_each_station_gets_every_named_value_whatever_the_others_rate(rig: Rig) -> None:
    """NAMED_VALUE_FLOAT carries one value a message, in turn: each channel has its own
    turn, so a station at half another's rate does not see every other value only."""
    named = mavlink.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT
    rig.receive(rig.a, _interval_command(named, 100_000, STATION_A))
    rig.receive(rig.b, _interval_command(named, 50_000, STATION_B))
    _fly(rig, 1.0)
    every = set(named_values_of(rig.vehicle.status()))
    assert len(every) == 3
    for station in (rig.a, rig.b):
        got = [m.name for m in station.sent if m.get_type() == "NAMED_VALUE_FLOAT"]
        assert set(got) == every
        # In turn: no name twice before every name once.
        assert got[: len(every)] == sorted(every)
