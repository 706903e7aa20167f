"""The vehicle's MAVLink mission: its items, what this vehicle can fly, and its file.

A mission is a tuple of ``MissionCommand`` indexed by MAVLink sequence number.
Item 0 is home, as ArduPilot keeps it: whatever a ground station uploads as
item 0 is accepted and ignored, and a download of item 0 returns the vehicle's
home (``home_command``: the dive point at the surface, lat = lon = 0, alt 0 m,
MAV_FRAME_GLOBAL). An empty mission (no items at all) is "no mission", as
after MISSION_CLEAR_ALL; a mission of home alone has nothing to fly.

Items this depth-and-pitch vehicle flies (``check_command`` refuses the others
at upload, with the MAV_MISSION_RESULT a ground station shows):

- MAV_CMD_NAV_WAYPOINT (16): go to depth -z m and hold param1 s there;
- MAV_CMD_NAV_LOITER_UNLIM (17): go to depth -z m and hold it;
- MAV_CMD_NAV_LOITER_TIME (19): go to depth -z m and hold it param1 s;
- MAV_CMD_NAV_RETURN_TO_LAUNCH (20): surface (home is at the surface);
- MAV_CMD_NAV_LAND (21): surface, as ArduSub reads LAND.

Depth items use the frames ArduSub flies, MAV_FRAME_GLOBAL_RELATIVE_ALT(_INT)
(altitude above home, the surface): z is the altitude in m, negative below the
surface; z = 0 means "the depth the vehicle is at when the item starts", as
ArduSub reads a zero altitude. Latitude and longitude are kept (a download
returns them) but not flown: this vehicle controls depth and pitch only.

Refusals, as ArduPilot's AP_Mission gives them: an unknown command
MAV_MISSION_UNSUPPORTED; another frame MAV_MISSION_UNSUPPORTED_FRAME; an
infinite param (or NaN, except param4 of WAYPOINT and LAND, where NaN means
"unchanged") MAV_MISSION_INVALID_PARAMn; a time outside 0..65535 s (ArduPilot
keeps it in 16 bits) MAV_MISSION_INVALID_PARAM1; a non-finite altitude or one
above the surface (ArduSub's "BAD NAV ALT", which ArduSub only finds when it
starts the item) MAV_MISSION_INVALID_PARAM7.

The file is the QGC WPL 110 text format that QGroundControl, MAVProxy
(``wp load`` / ``wp save``) and pymavlink's ``mavwp.MAVWPLoader`` read and write:
a ``QGC WPL 110`` header, then one tab-separated line per item
``seq current frame command p1 p2 p3 p4 lat lon alt autocontinue`` (lines
starting with ``#`` are comments, as MAVProxy writes them).
``MissionFile`` writes it atomically (a temporary file renamed over it), so
a crash never leaves half a mission.
"""

from __future__ import annotations

import math
import os
import struct
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

from hil.mavlink import mavlink

WPL_HEADER: Final = "QGC WPL 110"
#: Degrees <-> MISSION_ITEM_INT's integer degrees * 1e7.
E7: Final = 10_000_000
#: Longest time param1 can hold, s (ArduPilot stores it in 16 bits).
MAX_TIME_S: Final = 65535.0

NAV_WAYPOINT: Final[int] = mavlink.MAV_CMD_NAV_WAYPOINT
NAV_LOITER_UNLIM: Final[int] = mavlink.MAV_CMD_NAV_LOITER_UNLIM
NAV_LOITER_TIME: Final[int] = mavlink.MAV_CMD_NAV_LOITER_TIME
NAV_RETURN_TO_LAUNCH: Final[int] = mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH
NAV_LAND: Final[int] = mavlink.MAV_CMD_NAV_LAND
#: Items that carry a depth (z) in one of DEPTH_FRAMES.
DEPTH_COMMANDS: Final = frozenset({NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_LOITER_TIME, NAV_LAND})
#: Items that surface the vehicle.
SURFACE_COMMANDS: Final = frozenset({NAV_RETURN_TO_LAUNCH, NAV_LAND})
SUPPORTED_COMMANDS: Final = DEPTH_COMMANDS | SURFACE_COMMANDS
#: Altitude above home (the surface): the frames ArduSub flies.
DEPTH_FRAMES: Final = frozenset(
    {mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT}
)
#: Frames whose x, y are latitude and longitude (MISSION_ITEM carries degrees).
GLOBAL_FRAMES: Final = frozenset(
    {
        mavlink.MAV_FRAME_GLOBAL,
        mavlink.MAV_FRAME_GLOBAL_INT,
        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
        mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
    }
)
#: Commands whose param4 may be NaN (ArduPilot's sanity_check_params).
_NAN_PARAM4: Final = frozenset({NAV_WAYPOINT, NAV_LAND})
_INVALID_PARAM: Final = (
    mavlink.MAV_MISSION_INVALID_PARAM1,
    mavlink.MAV_MISSION_INVALID_PARAM2,
    mavlink.MAV_MISSION_INVALID_PARAM3,
    mavlink.MAV_MISSION_INVALID_PARAM4,
)
ACCEPTED: Final[int] = mavlink.MAV_MISSION_ACCEPTED


def _float32(x: float) -> float:
    """``x`` as the float32 the wire carries (NaN and inf kept)."""
    try:
        return struct.unpack("<f", struct.pack("<f", x))[0]
    except OverflowError:
        return math.copysign(math.inf, x)


@dataclass(frozen=True)
class MissionCommand:
    """One mission item as MISSION_ITEM_INT carries it (its seq is its index).

    ``x``/``y`` are latitude/longitude in degrees * 1e7 in the global frames
    (local frames: the raw integers); ``z`` is the altitude, m (float32).
    """

    command: int
    frame: int = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0
    autocontinue: int = 1

    @staticmethod
    def from_msg(msg: Any) -> MissionCommand:
        """From a MISSION_ITEM_INT, or a MISSION_ITEM (lat/lon degrees in global frames)."""
        if msg.get_type() == "MISSION_ITEM":
            x, y = _coordinates_e7(msg.frame, msg.x, msg.y)
        else:
            x, y = int(msg.x), int(msg.y)
        return MissionCommand(
            command=int(msg.command),
            frame=int(msg.frame),
            param1=float(msg.param1),
            param2=float(msg.param2),
            param3=float(msg.param3),
            param4=float(msg.param4),
            x=x,
            y=y,
            z=float(msg.z),
            autocontinue=int(msg.autocontinue),
        )

    @property
    def depth_m(self) -> float | None:
        """The depth this item goes to, m (positive down); None: the current depth."""
        if self.command in SURFACE_COMMANDS:
            return 0.0
        return None if self.z == 0.0 else -self.z

    @property
    def hold_s(self) -> float | None:
        """How long the item holds its depth once reached, s; None: forever."""
        if self.command == NAV_LOITER_UNLIM:
            return None
        if self.command in (NAV_WAYPOINT, NAV_LOITER_TIME):
            return float(self.param1)
        return 0.0

    @property
    def label(self) -> str:
        """The command's short name (``WAYPOINT``, ``LOITER_TIME``...)."""
        entry = mavlink.enums["MAV_CMD"].get(self.command)
        return (
            entry.name.removeprefix("MAV_CMD_NAV_").removeprefix("MAV_CMD_")
            if entry
            else str(self.command)
        )


def _coordinates_e7(frame: int, x: float, y: float) -> tuple[int, int]:
    """MISSION_ITEM's x, y as MISSION_ITEM_INT's (degrees * 1e7 in the global frames)."""
    if not (math.isfinite(x) and math.isfinite(y)):
        raise MissionItemError(
            mavlink.MAV_MISSION_INVALID_PARAM5_X
            if not math.isfinite(x)
            else (mavlink.MAV_MISSION_INVALID_PARAM6_Y),
            "x and y must be finite",
        )
    if frame not in GLOBAL_FRAMES:
        return round(x), round(y)
    if abs(x) > 90.0:
        raise MissionItemError(mavlink.MAV_MISSION_INVALID_PARAM5_X, f"latitude {x} out of range")
    if abs(y) > 180.0:
        raise MissionItemError(mavlink.MAV_MISSION_INVALID_PARAM6_Y, f"longitude {y} out of range")
    return round(x * E7), round(y * E7)


class MissionItemError(ValueError):
    """An item that cannot be converted or flown; ``result`` is its MAV_MISSION_RESULT."""

    def __init__(self, result: int, reason: str) -> None:
        super().__init__(reason)
        self.result = result


def home_command() -> MissionCommand:
    """Item 0 as a download returns it: home, the dive point at the surface."""
    return MissionCommand(NAV_WAYPOINT, frame=mavlink.MAV_FRAME_GLOBAL, z=0.0)


def result_name(result: int) -> str:
    entry = mavlink.enums["MAV_MISSION_RESULT"].get(result)
    return entry.name.removeprefix("MAV_MISSION_") if entry else str(result)


def check_command(seq: int, cmd: MissionCommand) -> tuple[int, str]:
    """(MAV_MISSION_RESULT, reason) of item ``seq``: ACCEPTED if this vehicle flies it."""
    if seq == 0:
        return ACCEPTED, ""  # home: ignored, as ArduPilot replaces it with its own
    if cmd.command not in SUPPORTED_COMMANDS:
        return mavlink.MAV_MISSION_UNSUPPORTED, f"command {cmd.command} is not supported"
    params = (cmd.param1, cmd.param2, cmd.param3, cmd.param4)
    for i, p in enumerate(params):
        nan_ok = i == 3 and cmd.command in _NAN_PARAM4
        if math.isinf(p) or (math.isnan(p) and not nan_ok):
            return _INVALID_PARAM[i], f"param{i + 1} {p} is not finite"
    if cmd.command in (NAV_WAYPOINT, NAV_LOITER_TIME) and not 0.0 <= cmd.param1 <= MAX_TIME_S:
        return (
            mavlink.MAV_MISSION_INVALID_PARAM1,
            f"time {cmd.param1:g} s is not in 0..{MAX_TIME_S:g} s",
        )
    if cmd.command in DEPTH_COMMANDS:
        if cmd.frame not in DEPTH_FRAMES:
            return mavlink.MAV_MISSION_UNSUPPORTED_FRAME, (
                f"frame {cmd.frame}: depths are altitudes above home (frame 3 or 6)"
            )
        if not math.isfinite(cmd.z) or cmd.z > 0.0:
            return mavlink.MAV_MISSION_INVALID_PARAM7, (
                f"altitude {cmd.z:g} m is above the surface or not finite"
            )
    return ACCEPTED, ""


def check_mission(items: Sequence[MissionCommand]) -> None:
    """Raise MissionItemError naming the first item this vehicle cannot fly."""
    for seq, cmd in enumerate(items):
        result, reason = check_command(seq, cmd)
        if result != ACCEPTED:
            raise MissionItemError(result, f"item {seq}: {result_name(result)}: {reason}")


# -- the QGC WPL 110 file -------------------------------------------------------------------
class MissionFileError(ValueError):
    """A mission file that cannot be read as a mission this vehicle flies."""


def _number(x: float) -> str:
    # repr is exact and float() reads it back; integers without a trailing ".0".
    return str(int(x)) if math.isfinite(x) and x == int(x) else repr(x)


def _coordinate(frame: int, v: int) -> str:
    return f"{v / E7:.7f}" if frame in GLOBAL_FRAMES else str(v)


def format_wpl(items: Sequence[MissionCommand], current: int = 0) -> str:
    """``items`` as QGC WPL 110 text (``current`` marks the current item)."""
    lines = [WPL_HEADER]
    for seq, c in enumerate(items):
        fields = [
            str(seq),
            "1" if seq == current else "0",
            str(c.frame),
            str(c.command),
            *(_number(p) for p in (c.param1, c.param2, c.param3, c.param4)),
            _coordinate(c.frame, c.x),
            _coordinate(c.frame, c.y),
            _number(c.z),
            str(c.autocontinue),
        ]
        lines.append("\t".join(fields))
    return "\n".join(lines) + "\n"


def parse_wpl(text: str, source: str = "mission") -> tuple[MissionCommand, ...]:
    """The items of QGC WPL 110 ``text``; MissionFileError names the line that is wrong."""
    lines = text.splitlines()
    if not lines or lines[0].strip() != WPL_HEADER:
        raise MissionFileError(f"{source}: line 1: expected {WPL_HEADER!r}")
    items: list[MissionCommand] = []
    for number, line in enumerate(lines[1:], start=2):
        if not line.strip() or line.startswith("#"):
            continue  # blank lines and MAVProxy's "# comment" lines
        fields = line.split()
        where = f"{source}: line {number}"
        if len(fields) != 12:
            raise MissionFileError(f"{where}: expected 12 fields, got {len(fields)}")
        try:
            seq, _current, frame, command = (int(f) for f in fields[:4])
            p1, p2, p3, p4, lat, lon, alt = (float(f) for f in fields[4:11])
            autocontinue = int(fields[11])
        except ValueError as exc:
            raise MissionFileError(f"{where}: {exc}") from None
        if seq != len(items):
            raise MissionFileError(f"{where}: item {seq} where {len(items)} was expected")
        try:
            x, y = _coordinates_e7(frame, lat, lon)
        except MissionItemError as exc:
            raise MissionFileError(f"{where}: {exc}") from None
        items.append(
            MissionCommand(
                command,
                frame,
                *(_float32(p) for p in (p1, p2, p3, p4)),
                x,
                y,
                _float32(alt),
                autocontinue,
            )
        )
    return tuple(items)


class MissionFile:
    """The mission kept at ``path`` across restarts (QGC WPL 110)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)

    def load(self) -> tuple[MissionCommand, ...]:
        """The stored mission (empty if there is no file); MissionFileError if it is
        unreadable or holds an item this vehicle cannot fly."""
        try:
            text = self.path.read_text(encoding="utf-8")
        except FileNotFoundError:
            return ()
        except (OSError, UnicodeDecodeError) as exc:
            raise MissionFileError(f"{self.path}: {exc}") from None
        items = parse_wpl(text, str(self.path))
        try:
            check_mission(items)
        except MissionItemError as exc:
            raise MissionFileError(f"{self.path}: {exc}") from None
        return items

    def save(self, items: Iterable[MissionCommand]) -> None:
        """Write ``items`` atomically (OSError if the file cannot be written)."""
        tmp = self.path.with_name(self.path.name + ".tmp")
        tmp.write_text(format_wpl(tuple(items)), encoding="utf-8")
        os.replace(tmp, self.path)
