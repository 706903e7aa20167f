"""The runner as a user starts it (``python -m hil ...``), and the processes it starts, by PID."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
#: The names of the runner's children, as their command lines show them.
CHILDREN = ("hil.udp_can", "autopilot", "plant_sim")


def start_runner(args: Sequence[str], log_dir: Path) -> subprocess.Popen[bytes]:
    """``python -m hil ARGS`` in the repository, its output to files in ``log_dir``."""
    log_dir.mkdir(parents=True, exist_ok=True)
    return subprocess.Popen(
        [sys.executable, "-m", "hil", *args],
        cwd=REPO,
        stdin=subprocess.DEVNULL,
        stdout=(log_dir / "runner.stdout").open("wb"),
        stderr=(log_dir / "runner.stderr").open("wb"),
    )


def children(pid: int) -> dict[str, int]:
    """The runner's live children: name (of ``CHILDREN``) -> PID."""
    found: dict[str, int] = {}
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            pids = (task / "children").read_text().split()
        except OSError:
            continue
        for child in pids:
            try:
                argv = Path(f"/proc/{child}/cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            words = [a.decode(errors="replace") for a in argv]
            for name in CHILDREN:
                if name in words:
                    found[name] = int(child)
    return found


def alive(pid: int) -> bool:
    """``pid`` runs (a zombie, dead and not yet reaped, does not count)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state not in ("Z", "X")


def wait_for(cond: Callable[[], bool], timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"{what}: not within {timeout_s} s")
        time.sleep(0.05)


def wait_children(runner: subprocess.Popen[bytes], timeout_s: float = 60.0) -> dict[str, int]:
    """The PIDs of the hub, the autopilot and the plant once all three run."""
    found: dict[str, int] = {}

    def all_three() -> bool:
        nonlocal found
        if runner.poll() is not None:
            raise AssertionError(f"the runner exited early with {runner.returncode}")
        found = children(runner.pid)
        return len(found) == len(CHILDREN)

    wait_for(all_three, timeout_s, "the runner's three processes")
    return found


def kill_all(pids: Sequence[int]) -> None:
    """Clean up after a failed test: SIGKILL whatever of ``pids`` still runs."""
    for pid in pids:
        if alive(pid):
            os.kill(pid, 9)
