"""The runner's own ground station (hil.runner.GroundStation) over real loopback sockets:
the scenario's actions go out as ArduSub takes them, at the vehicle's reported time."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator

import pytest

from hil.mavlink import MavEndpoint, mavlink
from hil.runner import GroundStation
from hil.scenario import GcsAction
from hil.units import M_PER_FT

WAIT_S = 2.0  # for a datagram to cross loopback; not a timing assertion
VEHICLE = (1, 1)


def _received(endpoint: MavEndpoint, count: int) -> list:
    got: list = []
    deadline = time.monotonic() + WAIT_S
    while len(got) < count and time.monotonic() < deadline:
        got.extend(endpoint.recv_all(0.05))
    return got


@contextlib.contextmanager
def _vehicle_link() -> Iterator[tuple[MavEndpoint, MavEndpoint]]:
    """The runner's ground-station socket and a vehicle talking to it, whose first
    heartbeat (a submarine's: whom the station addresses) is on its way."""
    gcs = MavEndpoint("udpin", "127.0.0.1", 0, source_system=255, source_component=190)
    try:
        vehicle = MavEndpoint("udpout", "127.0.0.1", gcs.port, *VEHICLE)
        try:
            vehicle.send(vehicle.mav.heartbeat_encode(mavlink.MAV_TYPE_SUBMARINE, 12, 0, 0, 0))
            yield gcs, vehicle
        finally:
            vehicle.close()
    finally:
        gcs.close()


def test_actions_due_at_the_vehicles_time_go_out_as_ardusub_takes_them() -> None:
    actions = (
        GcsAction(3.0, "disarm"),
        GcsAction(0.0, "arm"),
        GcsAction(2.0, "depth", 30.0),
        GcsAction(1.0, "mode", 2.0),
    )
    with _vehicle_link() as (gcs, vehicle):
        station = GroundStation(gcs, actions)
        vehicle.send(vehicle.mav.system_time_encode(0, 2500))  # 2.5 s on the vehicle's clock
        deadline = time.monotonic() + WAIT_S
        while station.vehicle_time_s < 2.5 and time.monotonic() < deadline:
            station.receive(0.05)
        assert station.vehicle_time_s == 2.5
        station.service()
        messages = _received(vehicle, 4)
        later = vehicle.recv_all(0.2)  # nothing else was due
    assert not later
    assert [m.get_type() for m in messages] == [
        "HEARTBEAT", "COMMAND_LONG", "COMMAND_LONG", "SET_POSITION_TARGET_GLOBAL_INT",
    ]  # fmt: skip
    beat, arm, mode, target = messages
    assert beat.type == mavlink.MAV_TYPE_GCS
    assert (arm.command, arm.param1) == (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    assert mode.command == mavlink.MAV_CMD_DO_SET_MODE
    assert (mode.param1, mode.param2) == (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 2.0)
    for cmd in (arm, mode):
        assert (cmd.target_system, cmd.target_component) == VEHICLE
    sent = [(s["action"], s["sent_at_vehicle_time_s"]) for s in station.sent]
    assert sent == [("arm", 2.5), ("mode", 2.5), ("depth", 2.5)]
    assert [a.action for a in station.pending] == ["disarm"]
    assert (target.target_system, target.target_component) == VEHICLE
    assert target.coordinate_frame == mavlink.MAV_FRAME_GLOBAL_INT
    # ArduSub's depth: alt in m, negative below the surface; only z is not ignored.
    assert target.alt == pytest.approx(-30.0 * M_PER_FT, rel=1e-6)
    assert target.type_mask & mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE == 0
    ignored = mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE
    assert target.type_mask & ignored == ignored


def test_a_lockstep_barrier_sends_what_is_due_and_names_the_next_stop() -> None:
    """At the barrier at 1.5 s: the heartbeat, arm and mode, then the TIMESYNC the vehicle
    answers; the next stop is the next action's time (2 s), before the next heartbeat's
    (2.5 s)."""
    actions = (GcsAction(0.0, "arm"), GcsAction(1.0, "mode", 2.0), GcsAction(2.0, "depth", 30.0))
    with _vehicle_link() as (gcs, vehicle):
        station = GroundStation(gcs, actions)
        # The answer to the first barrier's TIMESYNC (token 1), ahead of it: the station
        # waits for it, and then has it.
        vehicle.send(vehicle.mav.timesync_encode(1, 1))
        next_stop = station.at_barrier(1.5)
        messages = _received(vehicle, 4)
    assert next_stop == 2.0
    assert [m.get_type() for m in messages] == [
        "HEARTBEAT", "COMMAND_LONG", "COMMAND_LONG", "TIMESYNC",
    ]  # fmt: skip
    assert (messages[-1].tc1, messages[-1].ts1) == (0, 1)
    assert [s["action"] for s in station.sent] == ["arm", "mode"]
    assert [a.action for a in station.pending] == ["depth"]
