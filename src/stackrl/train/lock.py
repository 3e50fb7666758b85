"""One writer per run directory: an OS-level lock on ``RUN/.stackrl.lock``.

The lock is ``flock(LOCK_EX | LOCK_NB)`` on a file inside the run directory. The kernel
releases it when its holder's file is closed, which includes the holder dying by any signal,
SIGKILL included, so a killed run never leaves a stale lock: the file stays, the lock does not.
The holder writes who it is (pid, host, start time) into the file, for the message a second
writer gets. Readers (``stackrl evaluate``, ``stackrl.load``, ``stackrl table``) take no lock.
"""

from __future__ import annotations

import datetime
import fcntl
import json
import os
import socket
from pathlib import Path

from stackrl.algos.config import ConfigError

LOCK_NAME = ".stackrl.lock"
INHERIT_ENV = "STACKRL_RUN_LOCK_FD"


class RunDirInUse(ConfigError):
    """Another process holds the run directory's lock."""


def holder(run_dir: Path) -> dict | None:
    """Who holds (or last held) ``run_dir``'s lock, as written by :class:`RunLock`."""
    try:
        return json.loads((Path(run_dir) / LOCK_NAME).read_text())
    except (OSError, ValueError):
        return None


def describe(info: dict | None) -> str:
    if not info:
        return "another process (it has not said which yet)"
    return f"pid {info.get('pid')} on {info.get('host')}, started {info.get('started')}"


# The locks this process holds, by directory: a second acquire in the same process shares
# the first's (one process is one writer; flock would refuse a second descriptor of its own).
_HELD: dict[Path, list] = {}  # resolved path -> [fd, count]


class RunLock:
    """The exclusive lock of one run directory, held from :meth:`acquire` to :meth:`release`."""

    def __init__(self, run_dir: Path, fd: int):
        self.run_dir, self._fd = run_dir, fd
        self._key = Path(run_dir).resolve()

    @classmethod
    def acquire(cls, run_dir: str | Path) -> RunLock:
        """Take the lock of an existing directory at once, or raise :class:`RunDirInUse`
        naming the directory and the holder.

        A process started by a holder with the lock's descriptor inherited and named in
        ``STACKRL_RUN_LOCK_FD`` (``stackrl sweep`` starts its trainers so) adopts that lock
        instead: the two share it, and it is released when both have let go."""
        run_dir = Path(run_dir)
        path = run_dir / LOCK_NAME
        shared = _HELD.get(run_dir.resolve())
        if shared is not None:
            shared[1] += 1
            return cls(run_dir, shared[0])
        inherited = _inherited(path)
        if inherited is not None:
            return cls._holding(run_dir, inherited)
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise RunDirInUse(
                f"--out={str(run_dir)!r} is in use by {describe(holder(run_dir))}; one run "
                "writes to a directory at a time (wait for it, or stop it and --resume)"
            ) from None
        return cls._holding(run_dir, fd)

    @classmethod
    def _holding(cls, run_dir: Path, fd: int) -> RunLock:
        _HELD[run_dir.resolve()] = [fd, 1]
        info = {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "started": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        }
        os.ftruncate(fd, 0)
        os.pwrite(fd, (json.dumps(info) + "\n").encode(), 0)
        return cls(run_dir, fd)

    @property
    def fd(self) -> int | None:
        return self._fd

    def child_env(self) -> dict[str, str]:
        """The environment that lets a child process adopt this lock (pass ``fd`` to it)."""
        return {**os.environ, INHERIT_ENV: str(self._fd)}

    def release(self) -> None:
        if self._fd is None:
            return
        shared = _HELD.get(self._key)
        if shared is not None and shared[0] == self._fd:
            shared[1] -= 1
            if shared[1] == 0:
                del _HELD[self._key]
                os.close(self._fd)  # closing the descriptor releases the flock
        self._fd = None


def _inherited(path: Path) -> int | None:
    """The descriptor named by ``STACKRL_RUN_LOCK_FD`` if it is open on ``path`` (the same
    file: device and inode), else None."""
    text = os.environ.get(INHERIT_ENV)
    if not text or not text.isdigit():
        return None
    try:
        mine, theirs = os.fstat(int(text)), os.stat(path)
    except OSError:
        return None
    if (mine.st_dev, mine.st_ino) != (theirs.st_dev, theirs.st_ino):
        return None
    return int(text)


def remove_created_dirs(dirs: list[Path]) -> None:
    """Remove directories that were made to be locked (innermost first), each with the lock
    file in it; stop at the first one that holds anything else."""
    for d in dirs:
        try:
            (d / LOCK_NAME).unlink(missing_ok=True)
            d.rmdir()
        except OSError:
            return
