"""Authentication of CAN frames in the style of AUTOSAR SecOC (docs/can_security.md).

A secured frame carries its authentic data, the least significant bits of a
freshness value (FV) and a truncated MAC. Following SecOC profile 1
("24Bit-CMAC-8Bit-FV", AUTOSAR SWS SecureOnboardCommunication 7.10.3) in its MAC
length, with two departures forced by classic CAN's 8 bytes and the standard
library:

- the MAC is HMAC-SHA256 (the standard library's ``hmac``, no third-party AES), truncated to its
  first ``MAC_BITS`` = 24 bits;
- ``FV_TX_BITS`` = 4 bits of the FV travel (profile 1 sends 8): the frame's E2E
  rolling counter (hil.can_db) is the truncated FV, so the one field serves both.

The FV is a per-message counter of frames sent under the key (64 bits, starting at 0
for each key: the runner makes a new key per run). The MAC covers the SecOC data
id (the CAN ID, two bytes, low first), the authentic bytes and the full FV (8 bytes,
big-endian). A receiver rebuilds the full FV from the last one it accepted and the
received LSBs, as SecOC does (the smallest FV newer than the last with those LSBs),
and tries a few further epochs of 2**FV_TX_BITS when frames may have been lost:
as many as the time since the last accepted frame allows at the message's cycle
(``FreshnessVerifier``). A frame that verifies only with an FV already accepted is a
replay.

Nothing here reads a clock or a socket; the key never appears in a repr or a message.
"""

from __future__ import annotations

import hmac
import math
import os
import secrets
import stat
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from typing import Final

KEY_BYTES: Final = 32
MAC_BITS: Final = 24
MAC_BYTES: Final = MAC_BITS // 8
FV_TX_BITS: Final = 4
FV_EPOCH: Final = 1 << FV_TX_BITS
FV_BITS: Final = 64
#: Epochs a receiver tries at most: the first frame it ever sees (whose sender may
#: have started long before it) and after a long outage. 256 epochs of 16 frames are
#: 82 s of a 20 ms message.
MAX_EPOCHS: Final = 256
#: Frames the acceptance window allows per cycle time elapsed: a sender faster than
#: the DBC's cycle (a 100 Hz autopilot on a 20 ms message) stays inside it.
FRAMES_PER_CYCLE_MARGIN: Final = 4


class KeyFileError(ValueError):
    """A key file that cannot be used (missing, readable by others, not a key)."""


class SecOcKey:
    """A SecOC key; its bytes never appear in ``repr`` or ``str``."""

    __slots__ = ("_key", "_keyed")

    def __init__(self, key: bytes) -> None:
        if len(key) != KEY_BYTES:
            raise KeyFileError(f"a CAN key has {KEY_BYTES} bytes, got {len(key)}")
        self._key = bytes(key)
        # HMAC's key schedule done once: a copy of it costs half of ``hmac.digest``'s
        # call (1.0 against 2.0 us here), and a frame is MACed at every send and receipt.
        self._keyed = hmac.new(self._key, digestmod="sha256")

    def __repr__(self) -> str:
        return "SecOcKey(<secret>)"

    __str__ = __repr__

    def mac(self, data_id: int, authentic: bytes, freshness: int) -> bytes:
        """The truncated MAC (MAC_BYTES) of ``authentic`` under ``data_id`` (the CAN ID)
        and the full ``freshness`` value."""
        message = (
            (data_id & 0xFFFF).to_bytes(2, "little")
            + authentic
            + (freshness & ((1 << FV_BITS) - 1)).to_bytes(8, "big")
        )
        keyed = self._keyed.copy()
        keyed.update(message)
        return keyed.digest()[:MAC_BYTES]


def generate_key() -> SecOcKey:
    return SecOcKey(secrets.token_bytes(KEY_BYTES))


def write_key_file(path: str | Path) -> Path:
    """Write a new random key to ``path`` (hex, one line) with mode 0600; the path."""
    target = Path(path)
    fd = os.open(target, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.fchmod(fd, 0o600)  # an existing file keeps its mode through O_CREAT
        os.write(fd, (secrets.token_hex(KEY_BYTES) + "\n").encode())
    finally:
        os.close(fd)
    return target


def load_key(path: str | Path) -> SecOcKey:
    """The key in ``path`` (KEY_BYTES as hex); KeyFileError names the file, never the key.

    A file that its group or others may read or write is refused, as ssh refuses
    such a private key."""
    source = Path(path)
    try:
        mode = source.stat().st_mode
        text = source.read_text(encoding="ascii", errors="strict")
    except (OSError, UnicodeDecodeError) as exc:
        raise KeyFileError(
            f"CAN key file {source}: cannot read it ({type(exc).__name__})"
        ) from None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise KeyFileError(
            f"CAN key file {source}: mode {stat.S_IMODE(mode):04o} lets others read it; "
            f"chmod 600 {source}"
        )
    try:
        key = bytes.fromhex(text.strip())
    except ValueError:
        raise KeyFileError(f"CAN key file {source}: not {KEY_BYTES} bytes of hex") from None
    if len(key) != KEY_BYTES:
        raise KeyFileError(f"CAN key file {source}: not {KEY_BYTES} bytes of hex")
    return SecOcKey(key)


class Verdict(StrEnum):
    """What the verification of one frame found."""

    AUTHENTIC = "authentic"
    #: No FV in the acceptance window makes the MAC match: forged or corrupted.
    MAC = "mac"
    #: The MAC matches an FV already accepted: a replay, or a second sender of the key.
    REPLAY = "replay"


@dataclass(frozen=True)
class Verification:
    verdict: Verdict
    #: The full FV the frame carried (AUTHENTIC, REPLAY), else None.
    freshness: int | None = None


def candidate(last: int | None, lsb: int) -> int:
    """The smallest FV newer than ``last`` (None: none accepted yet) ending in ``lsb``."""
    base = 0 if last is None else last + 1
    return base + ((lsb - base) % FV_EPOCH)


def window_epochs(elapsed_s: float | None, cycle_s: float) -> int:
    """Epochs of FV_EPOCH frames to try after ``elapsed_s`` since the last accepted frame
    (None: no frame accepted yet, or no clock: the most)."""
    if elapsed_s is None or not math.isfinite(elapsed_s):
        return MAX_EPOCHS
    frames = max(elapsed_s, 0.0) / cycle_s * FRAMES_PER_CYCLE_MARGIN
    return min(MAX_EPOCHS, 1 + math.ceil(frames / FV_EPOCH))


@dataclass
class FreshnessVerifier:
    """Receiver side of one secured message: the last accepted FV and when (s)."""

    cycle_s: float
    last: int | None = None
    last_s: float | None = None

    def verify(
        self,
        key: SecOcKey,
        data_id: int,
        authentic: bytes,
        lsb: int,
        mac: bytes,
        now_s: float | None,
    ) -> Verification:
        """Check one frame at ``now_s`` (s, the receiver's clock; None: unknown); an
        authentic frame moves the freshness on."""
        elapsed = None if now_s is None or self.last_s is None else now_s - self.last_s
        if self.last is None:
            elapsed = None
        fv = candidate(self.last, lsb & (FV_EPOCH - 1))
        for _ in range(window_epochs(elapsed, self.cycle_s)):
            if hmac.compare_digest(key.mac(data_id, authentic, fv), mac):
                self.last = fv
                self.last_s = now_s
                return Verification(Verdict.AUTHENTIC, fv)
            fv += FV_EPOCH
        if self.last is not None:
            # Only to name the failure: the newest FV already accepted with these LSBs.
            old = self.last - ((self.last - lsb) % FV_EPOCH)
            if old >= 0 and hmac.compare_digest(key.mac(data_id, authentic, old), mac):
                return Verification(Verdict.REPLAY, old)
        return Verification(Verdict.MAC)
