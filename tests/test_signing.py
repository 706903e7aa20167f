"""MAVLink 2 signing (hil.mavlink, pymavlink's implementation of the standard scheme):
endpoints over real loopback sockets, and the autopilot runtime with signed links refusing
forged sensor data and unsigned ground-station commands."""

from __future__ import annotations

import os
import socket
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from autopilot.runtime import AutopilotProcessConfig, AutopilotRuntime
from hil.can_transport import CanConfig
from hil.mavlink import (
    LinkConfigError,
    MavEndpoint,
    UdpLinkConfig,
    load_signing_key,
    mavlink,
    unsigned_packet,
    write_signing_key,
)
from hil.tlog import TlogWriter, read_tlog
from tests.test_autopilot_process import DT, FakePlant

WAIT_S = 2.0  # deadline for a datagram to cross loopback; not a timing assertion
QUIET_S = 0.2  # how long "nothing arrives" is watched


@pytest.fixture
def key(tmp_path: Path) -> str:
    return str(write_signing_key(tmp_path / "link.key"))


@pytest.fixture
def other_key(tmp_path: Path) -> str:
    return str(write_signing_key(tmp_path / "other.key"))


def _heartbeat(ep: MavEndpoint) -> mavlink.MAVLink_message:
    return ep.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)


def _pair(rx_key: str | None, tx_key: str | None) -> tuple[MavEndpoint, MavEndpoint]:
    rx = MavEndpoint("udpin", "127.0.0.1", 0, 1, 1, signing_key_file=rx_key)
    tx = MavEndpoint("udpout", "127.0.0.1", rx.port, 255, 190, signing_key_file=tx_key)
    return rx, tx


def test_key_file_is_a_passphrase_hashed_as_mavproxy_does(tmp_path: Path) -> None:
    import hashlib

    path = tmp_path / "k"
    path.write_text("correct horse battery staple\n")
    path.chmod(0o600)
    assert load_signing_key(path) == hashlib.sha256(b"correct horse battery staple").digest()


def test_written_key_is_private_and_random(key: str, other_key: str) -> None:
    assert os.stat(key).st_mode & 0o777 == 0o600
    assert load_signing_key(key) != load_signing_key(other_key)


@pytest.mark.parametrize(
    ("content", "mode", "problem"),
    [("secret-passphrase\n", 0o644, "readable by group or others"), ("\n", 0o600, "empty")],
)
def test_bad_key_files_are_one_line_errors_that_never_show_the_key(
    tmp_path: Path, content: str, mode: int, problem: str
) -> None:
    path = tmp_path / "bad.key"
    path.write_text(content)
    path.chmod(mode)
    with pytest.raises(LinkConfigError) as err:
        MavEndpoint("udpin", "127.0.0.1", 0, 1, 1, signing_key_file=str(path))
    message = str(err.value)
    assert str(path) in message and problem in message and "\n" not in message
    assert "secret-passphrase" not in message
    with pytest.raises(LinkConfigError, match="cannot read"):
        load_signing_key(tmp_path / "missing.key")


def test_the_key_never_appears_in_the_configuration(key: str) -> None:
    config = UdpLinkConfig(signing_key_file=key)
    passphrase = Path(key).read_text().strip()
    with MavEndpoint.from_config(config) as ep:
        assert ep.signed
        for text in (repr(config), repr(ep.config), str(vars(ep.config))):
            assert passphrase not in text and load_signing_key(key).hex() not in text


def test_signed_messages_pass_unsigned_and_badly_signed_are_refused(
    key: str, other_key: str
) -> None:
    rx, signed = _pair(key, key)
    unsigned = MavEndpoint("udpout", "127.0.0.1", rx.port, 200, 1)
    wrong = MavEndpoint("udpout", "127.0.0.1", rx.port, 201, 1, signing_key_file=other_key)
    try:
        assert unsigned.send(_heartbeat(unsigned))
        assert wrong.send(_heartbeat(wrong))
        assert signed.send(_heartbeat(signed))
        msg = rx.recv(WAIT_S)
        assert msg is not None and msg.get_srcSystem() == 255
        assert rx.recv(QUIET_S) is None
        assert (rx.unsigned_refused, rx.bad_signature, rx.refused) == (1, 1, 2)
        # Only the authenticated sender became a peer the link answers.
        assert rx.peers == (signed.local_address,)
    finally:
        for ep in (rx, signed, unsigned, wrong):
            ep.close()


def test_a_mavlink1_packet_is_refused_on_a_signed_link(key: str) -> None:
    rx, _ = _pair(key, None)
    v1 = mavlink.MAVLink(None, srcSystem=9, srcComponent=1)
    v1.WIRE_PROTOCOL_VERSION = "1.0"
    packet = v1.heartbeat_encode(6, 8, 0, 0, 0).pack(v1, force_mavlink1=True)
    assert packet[0] == mavlink.PROTOCOL_MARKER_V1
    with rx, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
        raw.sendto(packet, ("127.0.0.1", rx.port))
        assert rx.recv(QUIET_S) is None
        assert rx.unsigned_refused == 1


def test_a_replayed_packet_is_refused(key: str) -> None:
    rx, tx = _pair(key, key)
    with rx, tx, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
        assert tx.send(_heartbeat(tx))
        msg = rx.recv(WAIT_S)
        assert msg is not None
        raw.sendto(msg.get_msgbuf(), ("127.0.0.1", rx.port))  # the same bytes again
        assert rx.recv(QUIET_S) is None
        assert rx.bad_signature == 1


def test_a_forged_far_future_timestamp_does_not_lock_the_sender_out(key: str) -> None:
    # pymavlink records a stream's timestamp before checking the signature: one forged
    # packet with the sender's ids and a far-future timestamp would refuse every genuine
    # packet after it. The endpoint checks the signature first.
    rx, tx = _pair(key, key)
    with rx, tx, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
        assert tx.send(_heartbeat(tx))
        genuine = rx.recv(WAIT_S)
        assert genuine is not None
        forged = bytearray(genuine.get_msgbuf())
        forged[-12:-6] = (2**48 - 1).to_bytes(6, "little")  # same link, ids; bad signature
        raw.sendto(bytes(forged), ("127.0.0.1", rx.port))
        assert rx.recv(QUIET_S) is None
        assert rx.bad_signature == 1
        assert tx.send(_heartbeat(tx))
        after = rx.recv(WAIT_S)
        assert after is not None and after.get_srcSystem() == 255


def test_logs_hold_the_packets_unsigned_the_same_whatever_the_key(
    tmp_path: Path, key: str, other_key: str
) -> None:
    """The sender's log of a signed link equals the log of the same traffic unsigned, so
    lockstep logs are byte-identical across runs with their own keys and wall-clock
    signing timestamps."""
    logs = []
    for name, k in (("a", key), ("b", other_key), ("plain", None)):
        path = tmp_path / f"{name}.tlog"
        tlog = TlogWriter(path, clock_usec=lambda: 7)
        rx = MavEndpoint("udpin", "127.0.0.1", 0, 1, 1, signing_key_file=k)
        tx = MavEndpoint("udpout", "127.0.0.1", rx.port, 2, 1, tlog, signing_key_file=k)
        with rx, tx:
            for t in range(5):
                hil = tx.mav.hil_sensor_encode(t * 20_000, *[0.0] * 9, 1013.0, 0, 0, 0, 1)
                assert tx.send(hil)
                assert rx.recv(WAIT_S) is not None
        tlog.close()
        logs.append(path.read_bytes())
    assert logs[0] == logs[1] == logs[2]
    assert [m.time_usec for m in read_tlog(tmp_path / "a.tlog").messages()] == [
        0,
        20_000,
        40_000,
        60_000,
        80_000,
    ]


def test_unsigned_packet_leaves_unsigned_and_damaged_packets_alone() -> None:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    plain = mav.heartbeat_encode(6, 8, 0, 0, 0).pack(mav)
    assert unsigned_packet(plain) == plain
    assert unsigned_packet(b"\xfd\x01") == b"\xfd\x01"


def _signed_frame(payload: bytes, msg_id: int = 0) -> bytes:
    """A MAVLink 2 packet with the signed flag and a signature block of zeros (only the
    framing matters here): header, payload, a CRC of zeros, 13 signature bytes."""
    header = bytes([0xFD, len(payload), 0x01, 0, 7, 1, 1])
    return header + msg_id.to_bytes(3, "little") + payload + bytes(2 + 13)


def test_unsigned_packet_takes_the_shortest_signed_frame_and_nothing_shorter() -> None:
    """25 bytes (no payload) is a whole signed frame: unsigned, its 12 bytes with the flag
    clear and the CRC of the header and HEARTBEAT's CRC extra; one byte less is left alone,
    as is a frame of another protocol or of an id outside the dialect."""
    shortest = _signed_frame(b"")
    assert len(shortest) == 25
    body = bytearray(shortest[:10])
    body[2] = 0
    crc = mavlink.x25crc(body[1:])
    crc.accumulate(bytes([mavlink.MAVLink_heartbeat_message.crc_extra]))
    assert unsigned_packet(shortest) == bytes(body) + crc.crc.to_bytes(2, "little")
    for cut in (shortest[:24], shortest[:22], shortest[:12]):
        assert unsigned_packet(cut) == cut
    v1 = bytes([0xFE]) + shortest[1:] + bytes(5)  # a MAVLink 1 marker, the signed bit set
    assert unsigned_packet(v1) == v1
    # ATTITUDE's id (30) with a third id byte: 0x01001E is no message of the dialect.
    outside = _signed_frame(bytes(28), msg_id=0x01001E)
    assert unsigned_packet(outside) == outside
    assert unsigned_packet(_signed_frame(bytes(28), msg_id=30)) != _signed_frame(bytes(28), 30)


# -- the autopilot runtime with signed links ------------------------------------------------
class SignedRig:
    """A lockstep runtime whose sensor and ground-station links are signed, a fake plant
    that signs its sensor data, and a ground station that holds the key."""

    def __init__(self, tmp_path: Path, key: str) -> None:
        channel = f"sig-{uuid.uuid4()}"
        self.gcs = MavEndpoint("udpin", "127.0.0.1", 0, 255, 190, signing_key_file=key)
        config = AutopilotProcessConfig(
            clock="lockstep",
            can=CanConfig(interface="virtual", channel=channel),
            sensor_link=UdpLinkConfig(role="udpin", port=0, signing_key_file=key),
            gcs_link=UdpLinkConfig(role="udpout", port=self.gcs.port, signing_key_file=key),
        )
        self.runtime = AutopilotRuntime(config)
        self.plant = FakePlant(channel, self.runtime.sensor_endpoint.port)
        self.plant.link.close()
        self.plant.link = MavEndpoint(
            "udpout", "127.0.0.1", self.runtime.sensor_endpoint.port, 42, 1, signing_key_file=key
        )
        self.inbox: list[mavlink.MAVLink_message] = []

    def tick(self, n: int = 1) -> None:
        for _ in range(n):
            self.plant.send_tick()
            assert self.runtime.run_once(WAIT_S)
            self.plant.received()
            self.plant.k += 1
            self.inbox += self.gcs.recv_all(0.0)

    def close(self) -> None:
        self.runtime.close()
        self.plant.close()
        self.gcs.close()


@pytest.fixture
def signed_rig(tmp_path: Path, key: str) -> Iterator[SignedRig]:
    rig = SignedRig(tmp_path, key)
    yield rig
    rig.close()


def test_forged_unsigned_sensor_data_is_refused(signed_rig: SignedRig) -> None:
    rig = signed_rig
    rig.tick(3)
    forger = MavEndpoint("udpout", "127.0.0.1", rig.runtime.sensor_endpoint.port, 42, 1)
    with forger:
        # The pressure of 60 ft, a tick ahead of the plant: unsigned, so never a sample.
        t = round((rig.plant.k * DT) * 1e6)
        forged = forger.mav.hil_sensor_encode(t, *[0.0] * 9, 2800.0, 0, 0, 0, 1)
        assert forger.send(forged)
        assert not rig.runtime.run_once(QUIET_S)
    rig.tick(2)
    assert rig.runtime.decoder.samples == 5
    assert rig.runtime.sensor_endpoint.unsigned_refused == 1
    assert rig.runtime.status_report()["sensor_link"]["unsigned_refused"] == 1


def test_unsigned_commands_are_refused_counted_and_announced_once(
    signed_rig: SignedRig, tmp_path: Path
) -> None:
    rig = signed_rig
    rig.tick(60)  # the vehicle's signed heartbeat reaches the ground station
    assert any(m.get_type() == "HEARTBEAT" for m in rig.inbox)
    intruder = MavEndpoint(
        "udpout", "127.0.0.1", rig.runtime.gcs_endpoint.local_address[1], 255, 190
    )
    with intruder:
        arm = intruder.mav.command_long_encode(1, 1, 400, 0, 1, 21196, 0, 0, 0, 0, 0)
        for _ in range(20):  # a burst of forged arm commands and parameter sets
            assert intruder.send(arm)
            assert intruder.send(
                intruder.mav.param_set_encode(
                    1, 1, b"FS_GCS_ENABLE", 0, mavlink.MAV_PARAM_TYPE_INT32
                )
            )
        # An untrusted source is parsed on a budget of wall time (hil.mavlink's input
        # budget, 2 % of it): ticks 20 ms of wall time apart give the burst at least 100
        # ms of parsing within these 250 ticks (5 s simulated, half the notice's
        # interval), however slowly a loaded host parses it; back to back they gave it
        # too little in a clean clone's `make test` here (17 of 40 refused).
        for _ in range(250):
            if rig.runtime.gcs_endpoint.unsigned_refused >= 40:
                break
            time.sleep(0.02)
            rig.tick()
    assert not rig.runtime.modes.armed
    assert rig.runtime.params.get("FS_GCS_ENABLE") != 0
    assert rig.runtime.gcs_endpoint.unsigned_refused == 40
    acks = [m for m in rig.inbox if m.get_type() == "COMMAND_ACK"]
    assert acks == []
    notices = [m.text for m in rig.inbox if m.get_type() == "STATUSTEXT" and "refused" in m.text]
    # One STATUSTEXT for the burst (the next is due REFUSAL_NOTICE_S later at the earliest).
    assert len(notices) == 1 and notices[0].startswith("Signing: refused ")
    # The genuine ground station, holding the key, is obeyed.
    gcs = rig.gcs
    assert gcs.send(gcs.mav.command_long_encode(1, 1, 511, 0, 30, 0, 0, 0, 0, 0, 0))
    rig.tick(3)
    assert [m.command for m in rig.inbox if m.get_type() == "COMMAND_ACK"] == [511]
