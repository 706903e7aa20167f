"""The control loop's lockup watchdog: a second thread that watches the tick age.

A loop stuck in a call that does not return (a blocking read, a bug that spins) sends
no PLANE_CMD; the servos' command timeout (the DBC's rule, 100 ms) then moves the
planes to their failsafe angle on its own, and stays the last line. What the loop
cannot do while stuck is say so: this thread logs the stall while it lasts (the
process log, as soon as the tick is ``limit_s`` old) and hands the loop a CRITICAL
event with the stall's length when it ticks again (the ground station's STATUSTEXT).
It sends nothing itself: the CAN bus and the links belong to the loop's thread.

Times are ``time.monotonic()`` seconds (wall clock: a real-time loop's time).
"""

from __future__ import annotations

import logging
import math
import threading
import time

log = logging.getLogger(__name__)


class LoopWatchdog:
    """Watches that ``kick()`` comes at least every ``limit_s`` s (in a daemon thread)."""

    def __init__(self, limit_s: float) -> None:
        if not (math.isfinite(limit_s) and limit_s > 0.0):
            raise ValueError(f"watchdog limit must be positive, got {limit_s!r}")
        self.limit_s = limit_s
        self.stalls = 0
        self.longest_s = 0.0
        self._lock = threading.Lock()
        self._last = time.monotonic()
        self._stalled_since: float | None = None
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._watch, name="loop-watchdog", daemon=True)

    def start(self) -> None:
        self._last = time.monotonic()
        self._thread.start()

    def stop(self) -> None:
        self._done.set()
        if self._thread.is_alive():
            self._thread.join(timeout=1.0)

    def kick(self) -> float | None:
        """The loop ticked; the length of the stall this ends (s), or None."""
        now = time.monotonic()
        with self._lock:
            since, self._stalled_since = self._stalled_since, None
            age, self._last = now - self._last, now
        if since is None:
            return None
        self.longest_s = max(self.longest_s, age)
        return age

    def _watch(self) -> None:
        while not self._done.wait(self.limit_s / 4.0):
            now = time.monotonic()
            with self._lock:
                age = now - self._last
                if age <= self.limit_s or self._stalled_since is not None:
                    continue
                self._stalled_since = self._last
                self.stalls += 1
            log.error("control loop stalled: no tick for %.3f s", age)

    def stats(self) -> dict[str, float | int]:
        return {"limit_s": self.limit_s, "stalls": self.stalls, "longest_s": self.longest_s}
