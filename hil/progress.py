"""A run's progress as the runner's ground station hears it: simulated time, speed (x real
time), depth and depth error (ft), mode, armed.

On a terminal a tqdm bar (with the scenario's duration as its total, none for a run
that goes until stopped); otherwise one line every ``LINE_PERIOD_S`` of wall time
(for logs and service managers); ``quiet``: nothing. Written to stderr, so stdout
keeps the summary only.
"""

from __future__ import annotations

import math
import sys
import time
from typing import IO, Any, Final

from tqdm import tqdm

from autopilot.gcs_link import mode_name
from hil.mavlink import mavlink
from hil.units import MM_PER_M, m_to_ft

LINE_PERIOD_S: Final = 10.0


class Progress:
    """Fed every message of the runner's ground station (``on_mavlink``) and called on
    every loop turn (``update``); ``close`` at the end."""

    def __init__(
        self,
        total_s: float | None,
        *,
        quiet: bool = False,
        stream: IO[str] | None = None,
        bar: bool | None = None,
    ) -> None:
        self.stream = sys.stderr if stream is None else stream
        self.quiet = quiet
        self.total_s = total_s
        self.time_s = 0.0
        self.depth_ft = math.nan
        self.depth_error_ft = math.nan
        self.mode = "?"
        self.armed = False
        self._last_line = time.monotonic()
        #: (wall s, simulated s) where the speed is measured from (moved every LINE_PERIOD_S).
        self._speed_ref = (self._last_line, 0.0)
        self._speed = 0.0
        use_bar = self.stream.isatty() if bar is None else bar
        self._bar: tqdm | None = None
        if not quiet and use_bar:
            self._bar = tqdm(
                total=total_s,
                unit="s",
                unit_scale=False,
                file=self.stream,
                # tqdm puts ", " before the postfix.
                bar_format=(
                    "{l_bar}{bar}| {n:.0f}/{total:.0f} s sim [{elapsed}<{remaining}]{postfix}"
                    if total_s is not None
                    else "{n:.0f} s sim [{elapsed}]{postfix}"
                ),
                mininterval=0.5,
                dynamic_ncols=True,
            )

    def on_mavlink(self, msg: Any) -> None:
        kind = msg.get_type()
        if kind == "HEARTBEAT" and msg.type == mavlink.MAV_TYPE_SUBMARINE:
            self.mode = mode_name(msg.custom_mode)
            self.armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        elif kind == "GLOBAL_POSITION_INT":
            self.depth_ft = m_to_ft(-msg.relative_alt / MM_PER_M)
            self.time_s = max(self.time_s, msg.time_boot_ms / 1000.0)
        elif kind == "NAV_CONTROLLER_OUTPUT":
            self.depth_error_ft = m_to_ft(msg.alt_error)
        elif kind in ("ATTITUDE", "SYSTEM_TIME"):
            self.time_s = max(self.time_s, msg.time_boot_ms / 1000.0)

    def speed(self) -> float:
        """Simulated s per wall s over the last ``LINE_PERIOD_S`` or so (start-up left out
        once it is that long past)."""
        now = time.monotonic()
        wall0, sim0 = self._speed_ref
        if now > wall0:
            self._speed = (self.time_s - sim0) / (now - wall0)
        if now - wall0 >= LINE_PERIOD_S:
            self._speed_ref = (now, self.time_s)
        return self._speed

    def describe(self) -> str:
        return (
            f"{self.speed():.1f}x depth {self.depth_ft:.1f} ft err {self.depth_error_ft:+.2f} ft "
            f"{self.mode} {'armed' if self.armed else 'disarmed'}"
        )

    def update(self) -> None:
        if self.quiet:
            return
        if self._bar is not None:
            if self.time_s > self._bar.n:
                self._bar.set_postfix_str(self.describe(), refresh=False)
                self._bar.update(self.time_s - self._bar.n)
            return
        now = time.monotonic()
        if now - self._last_line >= LINE_PERIOD_S:
            self._last_line = now
            self.stream.write(f"hil: t = {self.time_s:.1f} s, {self.describe()}\n")
            self.stream.flush()

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
