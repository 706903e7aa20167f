"""Mutated MAVLink datagrams for the bounded-time fuzz targets: valid packets of the
dialect with bits flipped, bytes cut, inserted or repeated, glued together, or plain
random bytes, drawn from a seeded generator (the failing input is reproducible)."""

from __future__ import annotations

import numpy as np

from hil.mavlink import mavlink


def valid_packets(mav: mavlink.MAVLink, rng: np.random.Generator, n: int) -> list[bytes]:
    """``n`` packets of random message types with random field bytes (packed by ``mav``)."""
    ids = sorted(mavlink.mavlink_map)
    packets = []
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    while len(packets) < n:
        cls = mavlink.mavlink_map[ids[int(rng.integers(len(ids)))]]
        payload = rng.integers(0, 256, cls.unpacker.size, dtype=np.uint8).tobytes()
        try:
            msg = parser.decode(_frame(cls, payload, mav))
            packets.append(msg.pack(mav))
        except Exception:  # a payload that does not re-pack (NaN in a char field...)
            continue
    return packets


def _frame(cls: type[mavlink.MAVLink_message], payload: bytes, mav: mavlink.MAVLink) -> bytearray:
    header = bytes([mavlink.PROTOCOL_MARKER_V2, len(payload), 0, 0, 0, mav.srcSystem, 1])
    header += cls.id.to_bytes(3, "little")
    crc = mavlink.x25crc(header[1:] + payload)
    crc.accumulate(bytes([cls.crc_extra]))
    return bytearray(header + payload + crc.crc.to_bytes(2, "little"))


def mutate(packets: list[bytes], rng: np.random.Generator) -> bytes:
    """One hostile datagram made from ``packets``."""
    base = bytearray(packets[int(rng.integers(len(packets)))])
    kind = int(rng.integers(7))
    if kind == 0:  # flip a few bits
        for _ in range(int(rng.integers(1, 4))):
            i = int(rng.integers(len(base)))
            base[i] ^= 1 << int(rng.integers(8))
    elif kind == 1:  # cut short
        base = base[: int(rng.integers(len(base)))]
    elif kind == 2:  # a length byte that lies
        base[1] = int(rng.integers(256))
    elif kind == 3:  # claim a signature it does not have
        base[2] |= mavlink.MAVLINK_IFLAG_SIGNED
    elif kind == 4:  # several packets glued, the last one cut
        glued = b"".join(packets[int(rng.integers(len(packets)))] for _ in range(3))
        base = bytearray(glued[: len(glued) - int(rng.integers(1, 10))])
    elif kind == 5:  # random bytes
        base = bytearray(rng.integers(0, 256, int(rng.integers(1, 600)), dtype=np.uint8))
    else:  # random bytes with MAVLink start bytes sprinkled in
        raw = rng.integers(0, 256, int(rng.integers(1, 600)), dtype=np.uint8)
        raw[:: int(rng.integers(2, 20))] = mavlink.PROTOCOL_MARKER_V2
        base = bytearray(raw.tobytes())
    return bytes(base)
