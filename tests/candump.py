"""Reading a recorded candump .log back as a user would: with cantools and the DBC."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

from hil import can_db


def cantools_decode(log: Path) -> list[str]:
    """The decoded lines ``python -m cantools decode --single-line hil/vehicle.dbc < log``
    prints (the lines that name a message), in order."""
    with log.open() as stdin:
        out = subprocess.run(
            [sys.executable, "-m", "cantools", "decode", "--single-line", str(can_db.DBC_PATH)],
            stdin=stdin,
            capture_output=True,
            text=True,
            timeout=60,
            check=True,
        ).stdout
    return [line for line in out.splitlines() if "::" in line]


#: A decoded line's raw frame and its authentication (the MAC and the CRC over it).
_RAW = re.compile(r" [0-9A-F]{3}#[0-9A-F]*")
_AUTH = re.compile(r", Mac: \d+, Crc: \d+")


def can_content(log: Path) -> list[str]:
    """What the frames of ``log`` say, stamps included, without their authentication: two
    runs under different per-run SecOC keys (hil.secoc) carry the same content with
    other MACs."""
    return [_AUTH.sub("", _RAW.sub("", line)) for line in cantools_decode(log)]
