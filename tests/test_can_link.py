"""The autopilot's side of the vehicle CAN (autopilot.can_link.VehicleCan) over a
python-can virtual bus pair: authenticated statuses, intrusions, a planned stop; and
over the UDP bus, the order in which its commands reach the servos and a recorder."""

from __future__ import annotations

from collections.abc import Iterator

import can
import numpy as np
import pytest

from autopilot.can_link import VehicleCan
from autopilot.modes import CRITICAL, INFO
from hil.can_db import (
    AUTOPILOT,
    BOW_STATUS,
    HEARTBEATS,
    PLANE_CMD,
    STERN_STATUS,
    TRIM_CMD,
    FrameEncoder,
    NodeState,
    RejectReason,
    frame_id,
)
from hil.secoc import SecOcKey, generate_key
from hil.udp_can import UdpCanBus
from tests.test_udp_can import QUIET_S, WAIT_S, _wait_for, running_hub

SERVO_TIMEOUT_S = 0.1


def _status(**overrides: float) -> dict[str, float]:
    values = {
        "MeasuredAngle": 4.0, "Ok": 1, "Jammed": 0, "OverLimit": 0, "CmdTimeoutFailsafe": 0,
        "AwaitingCmd": 0, "BusIntrusion": 0, "RejectedFrames": 0,
    }  # fmt: skip
    return values | overrides


class Link:
    """A VehicleCan on one end of a virtual bus, the plant's nodes' encoder on the other."""

    def __init__(self, channel: str, key: SecOcKey | None) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.plant = can.Bus(interface="virtual", channel=channel)
        self.can = VehicleCan(self.bus, key)
        self.nodes = FrameEncoder(key)

    def send(self, frame: can.Message, now_s: float) -> None:
        self.plant.send(frame)
        self.can.drain(now_s)

    def close(self) -> None:
        self.bus.shutdown()
        self.plant.shutdown()


@pytest.fixture
def link(request: pytest.FixtureRequest) -> Iterator[Link]:
    made = Link(f"test-can-link-{request.node.name}", generate_key())
    yield made
    made.close()


def test_authentic_statuses_are_used_forged_ones_rejected_and_reported(link: Link) -> None:
    link.send(link.nodes.encode(BOW_STATUS, _status()), 0.0)
    assert link.can.measured(0.0, SERVO_TIMEOUT_S, 1.0)[0] == pytest.approx(0.0698, abs=1e-4)
    assert link.can.pop_events() == []
    forger = FrameEncoder(generate_key())  # another key: its MACs fail
    forger.encode(BOW_STATUS, _status())  # its counter one ahead, as a spoofer's
    link.send(forger.encode(BOW_STATUS, _status(Jammed=1, Ok=0, MeasuredAngle=-20.0)), 0.01)
    report = link.can.servo_report("bow", 0.01, SERVO_TIMEOUT_S)
    assert report.reporting and not report.jammed
    assert link.can.measured(0.01, SERVO_TIMEOUT_S, 1.0)[0] == pytest.approx(0.0698, abs=1e-4)
    assert link.can.pop_events() == [(CRITICAL, "CAN intrusion (1): BOW_STATUS: a MAC failure")]
    for k in range(5):  # more within 10 s: counted, not announced again
        link.send(forger.encode(BOW_STATUS, _status(Jammed=1)), 0.02 + k * 0.02)
    assert link.can.pop_events() == []
    link.send(forger.encode(BOW_STATUS, _status(Jammed=1)), 10.5)
    assert link.can.pop_events() == [(CRITICAL, "CAN intrusion (7): BOW_STATUS: a MAC failure")]
    stats = link.can.stats()
    assert stats["intrusions"] == 7 and stats["rejected"][str(RejectReason.MAC)] == 7


def test_a_replayed_status_is_rejected(link: Link) -> None:
    frame = link.nodes.encode(STERN_STATUS, _status(MeasuredAngle=-3.0))
    link.send(frame, 0.0)
    link.send(link.nodes.encode(STERN_STATUS, _status(MeasuredAngle=-2.0)), 0.02)
    link.send(frame, 0.04)
    assert link.can.measured(0.04, SERVO_TIMEOUT_S, 1.0)[1] == pytest.approx(-0.0349, abs=1e-4)
    assert link.can.stats()["rejected"][str(RejectReason.REPLAY)] == 1
    assert [s for s, _ in link.can.pop_events()] == [CRITICAL]


def test_a_servo_reporting_bus_intrusion_raises_one_critical_event(link: Link) -> None:
    link.send(link.nodes.encode(BOW_STATUS, _status()), 0.0)
    for k in range(3):
        link.send(link.nodes.encode(BOW_STATUS, _status(BusIntrusion=1)), 0.02 * (k + 1))
    assert link.can.pop_events() == [(CRITICAL, "CAN intrusion: 2 PLANE_CMD senders (BOW_SERVO)")]


def test_a_servo_awaiting_its_first_command_is_no_timeout_fault(link: Link) -> None:
    link.send(link.nodes.encode(BOW_STATUS, _status(AwaitingCmd=1)), 0.0)
    report = link.can.servo_report("bow", 0.0, SERVO_TIMEOUT_S)
    assert report.reporting and report.fault is None
    link.send(link.nodes.encode(BOW_STATUS, _status(CmdTimeoutFailsafe=1, Ok=0)), 5.0)
    assert link.can.servo_report("bow", 5.0, SERVO_TIMEOUT_S).fault == "in command-timeout failsafe"


def test_a_planned_stop_is_no_fault_and_stops_the_vehicle(link: Link) -> None:
    link.send(link.nodes.encode(BOW_STATUS, _status()), 0.0)
    nodes = ("BOW_SERVO", "STERN_SERVO", "TRIM_PUMP")
    for node in nodes[:2]:
        link.send(
            link.nodes.encode(HEARTBEATS[node], {"State": NodeState.STOPPED, "Uptime": 9}), 0.01
        )
    report = link.can.servo_report("bow", 1.0, SERVO_TIMEOUT_S)
    assert not report.reporting and report.ever_reported and report.fault is None
    assert not link.can.vehicle_stopped
    link.send(
        link.nodes.encode(HEARTBEATS["TRIM_PUMP"], {"State": NodeState.STOPPED, "Uptime": 9}), 0.02
    )
    assert link.can.vehicle_stopped
    assert link.can.pop_events() == [(INFO, "Vehicle CAN nodes stopped: shutting down")]
    # A node that comes back is watched again.
    link.send(
        link.nodes.encode(HEARTBEATS["BOW_SERVO"], {"State": NodeState.OPERATIONAL, "Uptime": 0}),
        2.0,
    )
    assert not link.can.vehicle_stopped
    assert link.can.servo_report("bow", 2.0, SERVO_TIMEOUT_S).fault == "not reporting"


def test_a_forged_stopped_heartbeat_does_not_silence_a_lost_servo(link: Link) -> None:
    link.send(link.nodes.encode(BOW_STATUS, _status()), 0.0)
    forged = FrameEncoder().encode(
        HEARTBEATS["BOW_SERVO"], {"State": NodeState.STOPPED, "Uptime": 1}
    )
    link.send(forged, 0.01)
    assert link.can.servo_report("bow", 1.0, SERVO_TIMEOUT_S).fault == "not reporting"


def test_without_a_key_the_link_reads_the_e2e_frames() -> None:
    plain = Link("test-can-link-keyless", None)
    try:
        plain.send(plain.nodes.encode(BOW_STATUS, _status()), 0.0)
        assert plain.can.servo_report("bow", 0.0, SERVO_TIMEOUT_S).reporting
        assert plain.can.stats()["authenticated"] is False
    finally:
        plain.close()


def test_the_commands_reach_the_servos_at_once_and_the_listeners_after_the_flush() -> None:
    """On the UDP bus the recorder's copy of a tick's commands waits for flush_listeners,
    sent once PLANE_CMD is out: the servos, which have talked to the autopilot, get
    them first."""
    key = generate_key()
    with (
        running_hub() as hub,
        UdpCanBus(hub.channel) as recorder,
        UdpCanBus(hub.channel) as plant,
        UdpCanBus(hub.channel) as autopilot_bus,
    ):
        vehicle = VehicleCan(autopilot_bus, key)
        plant.send(FrameEncoder(key).encode(BOW_STATUS, _status()))  # the plant talks
        assert _wait_for(lambda: (vehicle.drain(0.0), vehicle.status[BOW_STATUS].received)[1])
        assert recorder.recv(WAIT_S) is not None  # the status's copy
        vehicle.send_commands(0.0, np.zeros(2), 0.0, True)
        sent = [frame_id(n) for n in (TRIM_CMD, PLANE_CMD, HEARTBEATS[AUTOPILOT])]
        got = [plant.recv(WAIT_S) for _ in sent]
        assert [f.arbitration_id for f in got if f is not None] == sent
        assert recorder.recv(QUIET_S) is None  # held
        vehicle.flush_listeners()
        copies = [recorder.recv(WAIT_S) for _ in sent]
        assert [f.arbitration_id for f in copies if f is not None] == sent
        assert vehicle.stats()["send_errors"] == 0
