"""The plant's CAN nodes (plant_sim.servo_nodes): servos and pump driven by frames and sim time."""

from __future__ import annotations

import math
from collections.abc import Mapping

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil import can_db
from hil.can_db import (
    BOW_STATUS,
    HEARTBEATS,
    PLANE_CMD,
    PLANE_CMD_ID,
    STERN_STATUS,
    TRIM_CMD,
    TRIM_CMD_ID,
    TRIM_STATUS,
    FrameEncoder,
    NodeState,
    RejectReason,
    decode,
)
from hil.config import ConfigError, from_mapping
from hil.secoc import SecOcKey, generate_key
from hil.units import deg_to_rad, rad_to_deg
from plant_sim.actuators import ActuatorConfig, ActuatorSet, PumpConfig, ServoConfig
from plant_sim.servo_nodes import (
    NodeBank,
    NodeBankConfig,
    NodeError,
    PlaneServoNode,
    PumpNode,
)

DT = can_db.cycle_time_s(PLANE_CMD)  # 20 ms: the autopilot's command period
#: Failsafe angle away from 0 deg so that "at the failsafe" cannot mean "never moved".
FAILSAFE_DEG = 2.0
CONFIG = ActuatorConfig(
    bow=ServoConfig(failsafe_deg=FAILSAFE_DEG), stern=ServoConfig(failsafe_deg=-FAILSAFE_DEG)
)


def plane(bow_deg: float, stern_deg: float, mode: str = "POSITION") -> dict[str, float | str]:
    return {"BowAngleCmd": bow_deg, "SternAngleCmd": stern_deg, "Mode": mode}


def trim(content_slug: float, mode: str = "POSITION") -> dict[str, float | str]:
    return {"TankContentCmd": content_slug, "Mode": mode}


def raw_plane(bow_deg: float, stern_deg: float, mode: int) -> dict[str, float]:
    return {"BowAngleCmd": bow_deg, "SternAngleCmd": stern_deg, "Mode": mode}


def crafted(name: str, values: Mapping[str, float], counter: int) -> can.Message:
    """A frame with a valid CRC carrying raw values the strict encoder refuses."""
    msg = can_db.message(name)
    data = bytearray(msg.encode({**values, "Counter": counter, "Mac": 0, "Crc": 0}, strict=False))
    data[-1] = can_db.e2e_crc(msg.frame_id, data[:-1])
    return can.Message(arbitration_id=msg.frame_id, data=data, is_extended_id=False)


class Rig:
    """Actuators, the node bank and an autopilot-side encoder, stepped in DT of sim time."""

    def __init__(
        self,
        actuators: ActuatorConfig = CONFIG,
        config: NodeBankConfig | None = None,
        key: SecOcKey | None = None,
    ) -> None:
        self.actuators = ActuatorSet(actuators)
        self.bank = NodeBank(self.actuators, config, key=key)
        self.encoder = FrameEncoder(key)
        self.steps = 0
        self.received: list[tuple[float, str, dict[str, float]]] = []

    @property
    def t(self) -> float:
        return self.steps * DT

    def send(self, name: str, values: Mapping[str, float | str]) -> None:
        self.bank.handle(self.encoder.encode(name, values), self.t)

    def run(
        self,
        duration_s: float,
        plane_cmd: Mapping[str, float | str] | None = None,
        trim_cmd: Mapping[str, float | str] | None = None,
    ) -> None:
        """Advance ``duration_s``; send the given commands every step (None: send nothing)."""
        for _ in range(round(duration_s / DT)):
            if plane_cmd is not None:
                self.send(PLANE_CMD, plane_cmd)
            if trim_cmd is not None:
                self.send(TRIM_CMD, trim_cmd)
            self.bank.poll(self.t)
            self.actuators.step(self.bank.command(), DT)
            self.steps += 1
            self.received.extend((self.t, *decode(f)) for f in self.bank.due_frames(self.t))

    def last(self, name: str) -> dict[str, float]:
        return next(values for _, n, values in reversed(self.received) if n == name)


def test_nodes_await_their_first_command_holding_and_not_in_failsafe() -> None:
    rig = Rig()
    rig.actuators.bow.reset(deg_to_rad(10.0))
    rig.actuators.pump.reset(12.3)
    rig.bank = NodeBank(rig.actuators)  # built on the reset actuators, as the plant does
    assert rig.bank.command() == pytest.approx([deg_to_rad(10.0), 0.0, 12.3], abs=1e-12)
    rig.run(6.0)  # 7 lag time constants (2.20)-(2.21): where a failsafe would have gone
    assert rad_to_deg(rig.actuators.bow.position) == pytest.approx(10.0, abs=1e-9)
    assert rig.actuators.pump.content == pytest.approx(12.3, abs=1e-12)
    for name in (BOW_STATUS, STERN_STATUS, TRIM_STATUS):
        status = rig.last(name)
        assert (status["AwaitingCmd"], status["CmdTimeoutFailsafe"], status["Ok"]) == (1, 0, 1)
    assert not any(node.in_failsafe for node in rig.bank.nodes)
    assert all(s.awaiting_command and s.timeouts == 0 for s in rig.bank.stats().nodes.values())
    rig.run(0.2, plane(5.0, 5.0), trim(20.0))
    for name in (BOW_STATUS, STERN_STATUS, TRIM_STATUS):
        assert (rig.last(name)["AwaitingCmd"], rig.last(name)["CmdTimeoutFailsafe"]) == (0, 0)


def test_position_command_and_measured_angle_in_status() -> None:
    rig = Rig()
    rig.run(2.0, plane(12.5, -7.0), trim(40.0))
    assert rig.bank.command() == pytest.approx(
        [deg_to_rad(12.5), deg_to_rad(-7.0), 40.0], abs=1e-12
    )
    bow_deg = rad_to_deg(rig.actuators.bow.position)
    assert bow_deg > 5.0  # it moved: the comparison below is not between two zeros
    for name, servo in ((BOW_STATUS, rig.actuators.bow), (STERN_STATUS, rig.actuators.stern)):
        status = rig.last(name)
        assert status["MeasuredAngle"] == pytest.approx(rad_to_deg(servo.position), abs=0.01)
        assert (status["Ok"], status["CmdTimeoutFailsafe"], status["RejectedFrames"]) == (1, 0, 0)
    pump = rig.last(TRIM_STATUS)
    assert pump["TankContent"] == pytest.approx(rig.actuators.pump.content, abs=0.05)
    assert pump["Ok"] == 1
    stats = rig.bank.stats().nodes
    assert stats["BOW_SERVO"].accepted == stats["TRIM_PUMP"].accepted == 100


def _wrong_crc(good: can.Message, _: FrameEncoder) -> can.Message:
    data = bytearray(good.data)
    data[0] ^= 0x04
    return can.Message(arbitration_id=good.arbitration_id, data=data, is_extended_id=False)


def _wrong_dlc(good: can.Message, _: FrameEncoder) -> can.Message:
    return can.Message(
        arbitration_id=good.arbitration_id, data=good.data[:-1], is_extended_id=False
    )


def _repeated_counter(_: can.Message, other: FrameEncoder) -> can.Message:
    return other.encode(PLANE_CMD, plane(20.0, 20.0))  # same counter as the last valid frame


def _skipped_counter(_: can.Message, other: FrameEncoder) -> can.Message:
    for _ in range(2):
        other.encode(PLANE_CMD, plane(20.0, 20.0))
    return other.encode(PLANE_CMD, plane(20.0, 20.0))  # last counter + 2


@pytest.mark.parametrize(
    ("corrupt", "reason"),
    [
        (_wrong_crc, RejectReason.CRC),
        (_wrong_dlc, RejectReason.LENGTH),
        (_repeated_counter, RejectReason.COUNTER_REPEAT),
        (_skipped_counter, RejectReason.COUNTER_SKIP),
    ],
)
def test_corrupted_frames_are_rejected_counted_and_ignored(corrupt, reason: RejectReason) -> None:
    rig = Rig()
    rig.send(PLANE_CMD, plane(5.0, -5.0))
    good_next = rig.encoder.encode(PLANE_CMD, plane(20.0, 20.0))  # counter 1
    other = FrameEncoder()  # a second sender whose counter starts at 0 as the first did
    rig.bank.handle(corrupt(good_next, other), rig.t)
    assert rig.bank.command()[:2] == pytest.approx([deg_to_rad(5.0), deg_to_rad(-5.0)], abs=1e-12)
    rig.run(DT)
    for node, status_name in (("BOW_SERVO", BOW_STATUS), ("STERN_SERVO", STERN_STATUS)):
        stats = rig.bank.stats().nodes[node]  # each servo checks with its own validator
        assert stats.rejected[str(reason)] == 1
        assert stats.rejected_total == 1 and stats.accepted == 1
        assert rig.last(status_name)["RejectedFrames"] == 1
    assert rig.bank.stats().nodes["TRIM_PUMP"].rejected_total == 0


def test_command_timeout_failsafe_and_recovery() -> None:
    timeout = can_db.command_timeout_s(PLANE_CMD)
    rig = Rig()
    rig.run(1.0, plane(10.0, -10.0))
    last_command = rig.t - DT
    while not rig.bank.bow.timed_out:
        rig.run(DT)
        assert rig.t < 2.0
    # Declared after the timeout, and within one more command cycle of it.
    assert timeout < rig.t - last_command <= timeout + DT + 1e-9
    assert rig.bank.command()[:2] == pytest.approx(
        [deg_to_rad(FAILSAFE_DEG), deg_to_rad(-FAILSAFE_DEG)], abs=1e-12
    )
    first_flag = next(t for t, n, v in rig.received if n == BOW_STATUS and v["CmdTimeoutFailsafe"])
    assert first_flag - last_command <= timeout + DT + 1e-9
    rig.run(1.0)
    assert rad_to_deg(rig.actuators.bow.position) < 5.0  # heading for the failsafe angle
    # Frames were lost in the outage: the next one's counter is not last + 1.
    for _ in range(5):
        rig.encoder.encode(PLANE_CMD, plane(0.0, 0.0))
    rig.send(PLANE_CMD, plane(15.0, -15.0))
    assert rig.bank.command()[:2] == pytest.approx([deg_to_rad(15.0), deg_to_rad(-15.0)], abs=1e-12)
    rig.run(0.1, plane(15.0, -15.0))
    assert (rig.last(BOW_STATUS)["CmdTimeoutFailsafe"], rig.last(BOW_STATUS)["Ok"]) == (0, 1)
    stats = rig.bank.stats().nodes["BOW_SERVO"]
    assert (stats.timeouts, stats.recoveries, stats.rejected_total) == (1, 2, 0)


def test_configured_timeout() -> None:
    rig = Rig(config=from_mapping(NodeBankConfig, {"plane_timeout_s": 0.3}))
    rig.run(1.0, plane(10.0, -10.0))
    rig.run(0.26)
    assert not rig.bank.bow.timed_out  # 0.28 s since the last command
    rig.run(0.06)
    assert rig.bank.bow.timed_out and rig.bank.stern.timed_out
    with pytest.raises(ConfigError, match="plane_timeout_s"):
        from_mapping(NodeBankConfig, {"plane_timeout_s": -0.1})


def _pump_rate(rig: Rig) -> float:
    """The pump's flow (slug/s) from its last two status frames, as a receiver gets it."""
    (t0, v0), (t1, v1) = [(t, v["TankContent"]) for t, n, v in rig.received if n == TRIM_STATUS][
        -2:
    ]
    return (v1 - v0) / (t1 - t0)


def test_pump_stops_on_timeout() -> None:
    rig = Rig()
    rig.run(2.0, trim_cmd=trim(100.0))
    assert _pump_rate(rig) == pytest.approx(PumpConfig().rate_slug_s, abs=0.5)
    rig.run(can_db.command_timeout_s(TRIM_CMD) + 0.12)  # TRIM_CMD has timed out
    stopped = rig.actuators.pump.content
    assert 5.0 < stopped < 100.0
    rig.run(2.0)
    assert rig.actuators.pump.content == stopped
    status = rig.last(TRIM_STATUS)
    assert _pump_rate(rig) == 0.0
    assert (status["CmdTimeoutFailsafe"], status["AwaitingCmd"], status["Ok"]) == (1, 0, 0)


def test_hold_keeps_the_present_angle_and_failsafe_mode_goes_to_failsafe() -> None:
    rig = Rig()
    rig.run(1.0, plane(20.0, -20.0), trim(100.0))
    bow, content = rig.actuators.bow.position, rig.actuators.pump.content
    assert 3.0 < rad_to_deg(bow) < 19.0  # caught moving
    rig.run(2.0, plane(25.0, 25.0, "HOLD"), trim(300.0, "HOLD"))  # values ignored in HOLD
    assert rig.actuators.bow.position == pytest.approx(bow, abs=1e-12)
    assert rig.actuators.pump.content == pytest.approx(content, abs=1e-12)
    assert (rig.last(BOW_STATUS)["Ok"], rig.last(TRIM_STATUS)["Ok"]) == (1, 1)
    rig.run(3.0, plane(25.0, 25.0, "FAILSAFE"), trim(300.0, "FAILSAFE"))
    assert rad_to_deg(rig.actuators.bow.position) == pytest.approx(FAILSAFE_DEG, abs=0.3)
    assert rig.actuators.pump.content == pytest.approx(content, abs=1e-12)
    status = rig.last(BOW_STATUS)
    assert (status["Ok"], status["CmdTimeoutFailsafe"]) == (0, 0)


def test_command_beyond_the_dbc_range_is_rejected() -> None:
    rig = Rig()
    rig.run(0.5, plane(10.0, 10.0))
    rig.bank.handle(crafted(PLANE_CMD, raw_plane(40.0, 0.0, 1), counter=25 % 16), rig.t)
    assert rig.bank.command()[0] == pytest.approx(deg_to_rad(10.0), abs=1e-12)
    assert rig.bank.stats().nodes["BOW_SERVO"].rejected[str(RejectReason.RANGE)] == 1


def test_command_beyond_the_servo_limit_is_clipped_by_the_servo_and_flagged() -> None:
    limited = ActuatorConfig(bow=ServoConfig(limit_deg=20.0), stern=ServoConfig())
    rig = Rig(limited)
    rig.run(10.0, plane(25.0, 0.0))  # 12 lag time constants, long enough to reach the limit
    assert rig.bank.command()[0] == pytest.approx(deg_to_rad(25.0), abs=1e-12)
    assert rad_to_deg(rig.actuators.bow.position) == pytest.approx(20.0, abs=0.05)
    status = rig.last(BOW_STATUS)
    assert (status["OverLimit"], status["Ok"]) == (1, 0)
    assert rig.last(STERN_STATUS)["OverLimit"] == 0
    assert status["MeasuredAngle"] <= 20.0


def test_jam_and_undefined_mode_are_reported() -> None:
    rig = Rig()
    rig.run(0.5, plane(10.0, 10.0))
    rig.actuators.bow.jam()
    rig.bank.handle(crafted(PLANE_CMD, raw_plane(-10.0, -10.0, 3), counter=25 % 16), rig.t)
    stats = rig.bank.stats().nodes["BOW_SERVO"]
    assert stats.rejected[str(RejectReason.RANGE)] == 1
    assert rig.bank.command()[0] == pytest.approx(deg_to_rad(10.0), abs=1e-12)
    rig.run(DT)
    status = rig.last(BOW_STATUS)
    assert (status["Jammed"], status["Ok"], status["RejectedFrames"]) == (1, 0, 1)
    assert rig.last(STERN_STATUS)["Jammed"] == 0


@pytest.mark.parametrize("obeys", [True, False])
def test_status_lost_silences_the_node_and_obeys_or_not(obeys: bool) -> None:
    rig = Rig()
    rig.run(1.0, plane(10.0, -10.0))
    rig.actuators.bow.set_status_lost(obeys)
    lost_at = rig.t
    rig.run(5.0, plane(-8.0, 6.0))
    bow_frames = {BOW_STATUS, HEARTBEATS["BOW_SERVO"]}
    assert not [n for t, n, _ in rig.received if t > lost_at and n in bow_frames]
    assert any(t > lost_at + 1.0 for t, n, _ in rig.received if n == STERN_STATUS)
    assert rad_to_deg(rig.actuators.stern.position) == pytest.approx(6.0, abs=0.5)
    # Obeying, the bow follows the command; deaf, it times out to its failsafe angle.
    expected = -8.0 if obeys else FAILSAFE_DEG
    assert rad_to_deg(rig.actuators.bow.position) == pytest.approx(expected, abs=0.5)
    assert rig.bank.bow.in_failsafe is not obeys
    # Deaf or not, a valid command is one (a lockstep plant's tick is answered).
    frame = rig.encoder.encode(PLANE_CMD, plane(0.0, 0.0))
    assert rig.bank.bow.handle(frame, rig.t) and rig.bank.stern.handle(frame, rig.t)
    assert rad_to_deg(rig.bank.bow.target) == pytest.approx(0.0 if obeys else FAILSAFE_DEG)
    rig.actuators.bow.clear_status_lost()
    rig.run(0.5, plane(-8.0, 6.0))
    status = rig.last(BOW_STATUS)
    assert (status["Ok"], status["CmdTimeoutFailsafe"]) == (1, 0)
    bow_deg = rad_to_deg(rig.actuators.bow.position)
    assert status["MeasuredAngle"] == pytest.approx(bow_deg, abs=0.01)  # the DBC's 0.01 deg
    # Back on its cycle: one status frame per cycle, no burst of the silent ones.
    resumed = [t for t, n, _ in rig.received if t > rig.t - 0.5 and n == BOW_STATUS]
    assert len(resumed) == round(0.5 / can_db.cycle_time_s(BOW_STATUS))


def test_cycle_times_over_ten_seconds() -> None:
    bank = NodeBank(ActuatorSet())
    frames: dict[str, list[float]] = {}
    for n in range(10_000):  # [0, 10) s in 1 ms steps
        t = n * 1e-3
        for frame in bank.due_frames(t):
            frames.setdefault(decode(frame)[0], []).append(t)
    assert abs(len(frames[BOW_STATUS]) - 500) <= 1
    assert abs(len(frames[STERN_STATUS]) - 500) <= 1
    assert abs(len(frames[TRIM_STATUS]) - 100) <= 1
    for node in ("BOW_SERVO", "STERN_SERVO", "TRIM_PUMP"):
        assert len(frames[HEARTBEATS[node]]) == 10
    gaps = [b - a for a, b in zip(frames[BOW_STATUS], frames[BOW_STATUS][1:], strict=False)]
    assert min(gaps) == pytest.approx(0.02, abs=1e-9) and max(gaps) == pytest.approx(0.02, abs=1e-9)


def test_accumulated_float_time_keeps_the_cycle() -> None:
    bank = NodeBank(ActuatorSet())
    t, count = 0.0, 0
    for _ in range(10_000):
        count += sum(decode(f)[0] == BOW_STATUS for f in bank.due_frames(t))
        t += 1e-3  # drifts from n * 1e-3 by rounding
    assert abs(count - 500) <= 1


def test_long_gap_gives_one_frame_of_each_and_no_drift() -> None:
    node = PlaneServoNode("bow", ActuatorSet().bow)
    assert len(node.due_frames(0.0)) == 2  # status and heartbeat
    names = [decode(f)[0] for f in node.due_frames(5.0)]
    assert names == [BOW_STATUS, HEARTBEATS["BOW_SERVO"]]
    assert node.due_frames(5.019) == []
    assert [decode(f)[0] for f in node.due_frames(5.02)] == [BOW_STATUS]
    heartbeat = decode(node.due_frames(6.0)[1])[1]
    assert (heartbeat["State"], heartbeat["Uptime"]) == (NodeState.OPERATIONAL, 6)


def test_malformed_frame_is_caught_and_counted() -> None:
    rig = Rig()
    bad = can.Message(arbitration_id=PLANE_CMD_ID, data=bytes(7), is_extended_id=False)
    bad.data = [300] * 7  # not bytes at all: the codec itself raises
    rig.bank.handle(bad, rig.t)
    stats = rig.bank.stats()
    assert stats.malformed == 1 and stats.last_error is not None
    rig.send(PLANE_CMD, plane(3.0, 3.0))  # the bank carries on
    assert rig.bank.command()[0] == pytest.approx(deg_to_rad(3.0), abs=1e-12)
    rig.bank.handle(can.Message(arbitration_id=0x123, data=b"\x01"), rig.t)
    assert rig.bank.stats().ignored == 1


@settings(max_examples=300, deadline=None)
@given(
    can_id=st.sampled_from([PLANE_CMD_ID, TRIM_CMD_ID, 0x000, 0x7FF]),
    data=st.binary(min_size=0, max_size=8),
    extended=st.booleans(),
)
def test_garbage_never_raises_out_of_the_bank(can_id: int, data: bytes, extended: bool) -> None:
    bank = NodeBank(ActuatorSet(CONFIG))
    frame = can.Message(arbitration_id=can_id, data=data, is_extended_id=extended)
    bank.handle(frame, 0.0)
    bank.poll(0.01)
    bank.due_frames(0.02)
    bow = bank.stats().nodes["BOW_SERVO"]
    if not bow.accepted:
        assert bank.command()[0] == 0.0  # awaiting: holding where it was built
    assert all(math.isfinite(v) for v in bank.command())


def test_bad_arguments() -> None:
    with pytest.raises(NodeError, match="which"):
        PlaneServoNode("port", ActuatorSet().bow)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="timeout_s"):
        PumpNode(ActuatorSet().pump, timeout_s=0.0)
    bank = NodeBank(ActuatorSet())
    bank.poll(1.0)
    bank.poll(1.0 - 1e-12)  # rounding in the caller's time arithmetic is tolerated
    with pytest.raises(NodeError, match="backwards"):
        bank.poll(0.5)


def test_frames_flow_over_a_virtual_bus_pair() -> None:
    autopilot = can.Bus(interface="virtual", channel="test-servo-nodes")
    plant_bus = can.Bus(interface="virtual", channel="test-servo-nodes")
    try:
        actuators = ActuatorSet(CONFIG)
        bank = NodeBank(actuators)
        encoder = FrameEncoder()
        statuses: list[dict[str, float]] = []
        for n in range(50):  # lockstep: one command, one plant step, the due status frames
            t = n * DT
            autopilot.send(encoder.encode(PLANE_CMD, plane(8.0, -4.0)))
            received = plant_bus.recv(timeout=1.0)
            assert received is not None
            bank.handle(received, t)
            actuators.step(bank.command(), DT)
            for frame in bank.due_frames(t + DT):
                plant_bus.send(frame)
            while (reply := autopilot.recv(timeout=0.0)) is not None:
                name, values = decode(reply)
                if name == BOW_STATUS:
                    statuses.append(values)
        assert len(statuses) == 50
        assert statuses[-1]["MeasuredAngle"] == pytest.approx(
            rad_to_deg(actuators.bow.position), abs=0.01
        )
        assert statuses[-1]["MeasuredAngle"] > 2.0
        assert (statuses[-1]["CmdTimeoutFailsafe"], statuses[-1]["Ok"]) == (0, 1)
        assert bank.stats().nodes["BOW_SERVO"].accepted == 50
    finally:
        autopilot.shutdown()
        plant_bus.shutdown()


def _spoof_after_each(rig: Rig, seconds: float, spoofer: FrameEncoder) -> None:
    """The attack of issue 16: after each genuine PLANE_CMD, one with counter + 1 that
    commands +25/-25 deg, from a sender with ``spoofer``'s key (or none)."""
    for _ in range(round(seconds / DT)):
        genuine = rig.encoder.encode(PLANE_CMD, plane(5.0, -5.0))
        rig.bank.handle(genuine, rig.t)
        counter = int(decode(genuine)[1]["Counter"])
        while True:  # the spoofer's own counter, brought to the genuine one's + 1
            forged = spoofer.encode(PLANE_CMD, plane(25.0, -25.0))
            if int(decode(forged)[1]["Counter"]) == (counter + 1) % 16:
                break
        rig.bank.handle(forged, rig.t)
        rig.bank.poll(rig.t)
        rig.actuators.step(rig.bank.command(), DT)
        rig.steps += 1
        rig.received.extend((rig.t, *decode(f)) for f in rig.bank.due_frames(rig.t))


def test_with_a_key_a_spoofer_cannot_move_the_planes_and_is_reported() -> None:
    key = generate_key()
    rig = Rig(key=key)
    _spoof_after_each(rig, 3.0, FrameEncoder())  # no key: Mac = 0
    assert rad_to_deg(rig.actuators.bow.position) == pytest.approx(5.0, abs=0.2)
    assert rad_to_deg(rig.actuators.stern.position) == pytest.approx(-5.0, abs=0.2)
    for node, status in (("BOW_SERVO", BOW_STATUS), ("STERN_SERVO", STERN_STATUS)):
        stats = rig.bank.stats().nodes[node]
        assert stats.accepted == 150 and stats.timeouts == 0
        assert stats.intrusions == stats.rejected[str(RejectReason.MAC)] == 150
        assert rig.last(status)["BusIntrusion"] == 1 and rig.last(status)["Ok"] == 1
    assert rig.last(TRIM_STATUS)["BusIntrusion"] == 0


def test_with_a_key_a_second_key_holder_is_detected() -> None:
    key = generate_key()
    rig = Rig(key=key)
    _spoof_after_each(rig, 1.0, FrameEncoder(key))
    stats = rig.bank.stats().nodes["BOW_SERVO"]
    # The key holder's frames authenticate; the genuine ones after them are replays.
    assert stats.rejected[str(RejectReason.REPLAY)] >= 49
    assert stats.intrusions == stats.rejected[str(RejectReason.REPLAY)]
    assert rig.last(BOW_STATUS)["BusIntrusion"] == 1


def test_without_a_key_the_spoofer_is_still_detected() -> None:
    rig = Rig()
    _spoof_after_each(rig, 1.0, FrameEncoder())
    stats = rig.bank.stats().nodes["BOW_SERVO"]
    # E2E alone cannot keep the spoofer out (why SecOC), but a genuine frame rejected as
    # a repeat of other data gives it away.
    assert stats.intrusions >= 49
    assert rig.last(BOW_STATUS)["BusIntrusion"] == 1


def test_with_a_key_frames_resynchronise_after_an_outage_and_replays_are_refused() -> None:
    key = generate_key()
    rig = Rig(key=key)
    rig.run(1.0, plane(10.0, -10.0))
    recorded = rig.encoder.encode(PLANE_CMD, plane(10.0, -10.0))
    rig.bank.handle(recorded, rig.t)
    rig.run(3.0)  # an outage: the commands time out
    assert rig.bank.bow.timed_out
    for _ in range(97):  # 97 frames lost on the way: six epochs of the 4-bit counter
        rig.encoder.encode(PLANE_CMD, plane(0.0, 0.0))
    rig.bank.handle(recorded, rig.t)  # a replay after the timeout is still refused
    assert rig.bank.bow.timed_out
    rig.send(PLANE_CMD, plane(15.0, -15.0))
    assert not rig.bank.bow.timed_out
    assert rig.bank.command()[:2] == pytest.approx([deg_to_rad(15.0), deg_to_rad(-15.0)], abs=1e-12)
    stats = rig.bank.stats().nodes["BOW_SERVO"]
    assert stats.rejected[str(RejectReason.REPLAY)] == 1 and stats.rejected_total == 1


def test_shutdown_frames_announce_a_planned_stop() -> None:
    key = generate_key()
    bank = NodeBank(ActuatorSet(), key=key)
    bank.due_frames(0.0)
    frames = bank.shutdown_frames(2.5)
    validator = can_db.FrameValidator([HEARTBEATS[n] for n in HEARTBEATS if n != "AUTOPILOT"], key)
    decoded = [validator.validate(f, 2.5) for f in frames]
    assert [d.name for d in decoded] == [
        HEARTBEATS[n] for n in ("BOW_SERVO", "STERN_SERVO", "TRIM_PUMP")
    ]
    assert all(d.values["State"] == NodeState.STOPPED for d in decoded)
