"""Process lifecycle of a HIL run: children that end with their parent, stop signals, locks.

- ``die_with_parent()``: called first thing by each process the runner starts (the
  CAN hub, the autopilot, the plant). When the runner named itself in the
  environment (``PARENT_ENV``, set by ``child_env()``), the process asks the kernel
  for SIGTERM when its parent dies (Linux ``prctl(PR_SET_PDEATHSIG)``) and, for
  what the kernel does not cover (another OS, a parent that died before the call),
  a thread compares ``os.getppid()`` with the runner's pid every
  ``PARENT_CHECK_S``. Either way the process gets SIGTERM, its own handler closes
  its logs, and if it has not ended ``HARD_EXIT_S`` later it exits anyway: a
  runner killed with SIGKILL leaves nothing behind for more than 2 s. A process
  started by hand (no ``PARENT_ENV``) is left alone.
- ``StopSignals``: the runner's SIGINT, SIGTERM and SIGHUP become ``Interrupted``
  raised in the main thread, except inside ``deferred()`` (the orderly shutdown),
  where they are only noted; ``received`` says which came first.
- ``DirLock``: an output directory used by one live run at a time (``fcntl.flock``
  on a lock file in it: the kernel releases it when the run dies, however it dies).
- ``PortLock``: the same, host-wide, for a ground-station endpoint, so two runs
  never send one vehicle's telemetry to the same ground-station port.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import fcntl
import os
import signal
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from types import FrameType
from typing import Final

#: The environment variable a child reads its runner's pid from.
PARENT_ENV: Final = "SUBSMC_HIL_PARENT_PID"
#: How often the watcher compares the parent pid, s.
PARENT_CHECK_S: Final = 0.2
#: After SIGTERM for a dead parent, the process exits by force this much later, s.
HARD_EXIT_S: Final = 1.2
#: Exit code of a process that had to end by force after its parent died.
EXIT_ORPHANED: Final = 1
_PR_SET_PDEATHSIG: Final = 1
#: The signals that stop a run, as a service manager, a terminal or ``timeout`` send them.
STOP_SIGNALS: Final = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
LOCK_FILE: Final = ".hil-run.lock"


class LockError(RuntimeError):
    """A directory or port that a live run holds, or a lock that cannot be taken."""


# -- children ---------------------------------------------------------------------------------
def child_env(base: dict[str, str] | None = None) -> dict[str, str]:
    """The environment for a child that is to end with this process."""
    env = dict(os.environ if base is None else base)
    env[PARENT_ENV] = str(os.getpid())
    return env


def _set_pdeathsig(sig: int) -> bool:
    """Ask the Linux kernel for ``sig`` when the parent dies; False where unavailable."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        return libc.prctl(_PR_SET_PDEATHSIG, sig, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def _orphaned(parent: int) -> None:
    """The parent is gone: SIGTERM to this process (its handler shuts down), then force."""
    os.kill(os.getpid(), signal.SIGTERM)
    time.sleep(HARD_EXIT_S)
    os._exit(EXIT_ORPHANED)


def _watch(parent: int) -> None:
    while os.getppid() == parent:
        time.sleep(PARENT_CHECK_S)
    _orphaned(parent)


def die_with_parent() -> int | None:
    """End this process when the runner that started it dies (see the module docstring);
    the runner's pid, or None when it was not started by one (nothing is done)."""
    text = os.environ.get(PARENT_ENV)
    if text is None or not text.isdigit():
        return None
    parent = int(text)
    # The children of this process are not the runner's: they keep their own parent check.
    os.environ.pop(PARENT_ENV, None)
    _set_pdeathsig(signal.SIGTERM)
    # After the prctl: a parent that died before it is seen here (reparented already).
    threading.Thread(target=_watch, args=(parent,), name="parent-watch", daemon=True).start()
    return parent


# -- the runner's stop signals ----------------------------------------------------------------
class Interrupted(BaseException):
    """A stop signal reached the runner."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


class StopSignals:
    """SIGINT, SIGTERM and SIGHUP raise ``Interrupted`` in the main thread (outside
    ``deferred()``); the previous handlers come back at ``restore()`` / leaving the context."""

    def __init__(self) -> None:
        self.received: int | None = None
        self._deferring = 0
        self._previous: dict[int, object] = {}

    def install(self) -> StopSignals:
        for sig in STOP_SIGNALS:
            self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def restore(self) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)  # type: ignore[arg-type]
        self._previous.clear()

    def __enter__(self) -> StopSignals:
        return self.install()

    def __exit__(self, *_exc: object) -> None:
        self.restore()

    def _handle(self, signum: int, _frame: FrameType | None) -> None:
        if self.received is None:
            self.received = signum
        if not self._deferring:
            raise Interrupted(signum)

    @contextlib.contextmanager
    def deferred(self) -> Iterator[None]:
        """A block a stop signal does not interrupt (it is noted in ``received``)."""
        self._deferring += 1
        try:
            yield
        finally:
            self._deferring -= 1


#: The runner's handlers while ``hil.__main__`` runs (None: signals as Python has them).
active: StopSignals | None = None


@contextlib.contextmanager
def shutdown_block() -> Iterator[None]:
    """A block (stopping the processes, closing the logs) that the active ``StopSignals``
    does not interrupt; a plain block when there are none."""
    with active.deferred() if active is not None else contextlib.nullcontext():
        yield


# -- locks --------------------------------------------------------------------------------------
class _Flock:
    """An exclusive, non-blocking ``flock`` on ``path``, holding this process's pid."""

    def __init__(self, path: Path, what: str) -> None:
        self.path = path
        self._what = what
        self._fd: int | None = None

    def acquire(self) -> None:
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        except OSError as exc:
            raise LockError(f"cannot lock {self._what}: {exc.strerror or exc}") from exc
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(fd, 32).decode(errors="replace").strip() or "?"
            os.close(fd)
            raise LockError(f"{self._what} is in use by a live run (pid {holder})") from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._fd = fd

    def release(self) -> None:
        fd, self._fd = self._fd, None
        if fd is not None:
            os.close(fd)  # closing releases the lock; the file stays (unlinking would race)

    def __enter__(self) -> _Flock:
        self.acquire()
        return self

    def __exit__(self, *_exc: object) -> None:
        self.release()


class DirLock(_Flock):
    """The output directory ``out_dir`` for one live run at a time."""

    def __init__(self, out_dir: Path) -> None:
        super().__init__(out_dir / LOCK_FILE, f"output directory {out_dir}")


class PortLock(_Flock):
    """A ground-station endpoint (``name``, e.g. ``udpout:127.0.0.1:14550``) for one live
    run at a time on this host (a lock file per endpoint in the temporary directory)."""

    def __init__(self, name: str) -> None:
        folder = Path(tempfile.gettempdir()) / f"subsmc-hil-{os.getuid()}"
        folder.mkdir(mode=0o700, exist_ok=True)
        super().__init__(folder / (name.replace(":", "_") + ".lock"), f"ground station {name}")


def prepare_out_dir(out_dir: Path) -> None:
    """Create ``out_dir``; a path that cannot be one (a file, under a file, unwritable) is a
    ``LockError`` with a one-line reason."""
    if out_dir.exists() and not out_dir.is_dir():
        raise LockError(f"output directory {out_dir} is a file")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise LockError(f"cannot create output directory {out_dir}: {exc.strerror or exc}") from exc
    if not os.access(out_dir, os.W_OK | os.X_OK):
        raise LockError(f"output directory {out_dir} is not writable")
