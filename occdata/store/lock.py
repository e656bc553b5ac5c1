"""The writer lock of a store: an exclusive, non-blocking ``fcntl.flock`` on ``STORE/.lock``.

One process writes a store at a time (converting, committing, adding a label set); readers take no lock. The
lock is tied to the open file, so it is released when the holder closes it or dies — a crashed writer never
leaves a stale lock behind. The holder writes its pid into the file so a refused writer can name it.
"""

from __future__ import annotations

import fcntl
import json
import os
import socket
import time
from pathlib import Path

from occdata.errors import StoreError

LOCK_NAME = ".lock"


class StoreLock:
    """Exclusive writer lock of the store at ``root``.

    Parameters
    ----------
    root
        The store folder (must exist).

    Examples
    --------
    >>> with StoreLock(root):  # doctest: +SKIP
    ...     ...  # write
    """

    def __init__(self, root: str | Path):
        self.root = Path(root)
        self.path = self.root / LOCK_NAME
        self._fd: int | None = None
        self._pid = os.getpid()

    @property
    def held(self) -> bool:
        """Whether this object holds the lock now."""
        return self._fd is not None

    def acquire(self) -> StoreLock:
        """Take the lock, or raise at once if another process (or another writer object) holds it.

        Raises
        ------
        StoreError
            The store is being written by another process; the message names its pid.
        """
        if self._fd is not None:
            return self
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as e:
            raise StoreError(f"cannot create the lock file {self.path}: {e.strerror}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _read_holder(fd)
            os.close(fd)
            who = f"pid {holder.get('pid', 'unknown')}"
            if holder.get("host") and holder.get("host") != socket.gethostname():
                who += f" on {holder['host']}"
            raise StoreError(
                f"{self.root} is being written by another process ({who}, since {holder.get('since', '?')}); "
                "wait for it to finish or stop it, then try again"
            ) from None
        except OSError as e:
            os.close(fd)
            raise StoreError(f"cannot lock {self.path}: {e.strerror}") from None
        info = {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "since": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        }
        os.ftruncate(fd, 0)
        os.pwrite(fd, (json.dumps(info) + "\n").encode(), 0)
        self._fd = fd
        self._pid = os.getpid()
        return self

    def release(self) -> None:
        """Release the lock (idempotent). The lock file stays; it is empty of meaning without a holder."""
        if self._fd is None:
            return
        fd, self._fd = self._fd, None
        if os.getpid() != self._pid:  # a forked child shares the parent's lock: never unlock it from here
            os.close(fd)
            return
        try:
            os.ftruncate(fd, 0)
        except OSError:
            pass
        try:
            fcntl.flock(fd, fcntl.LOCK_UN)
        finally:
            os.close(fd)

    def __enter__(self) -> StoreLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


def _read_holder(fd: int) -> dict:
    try:
        text = os.pread(fd, 4096, 0).decode("utf-8", "replace").strip()
        return json.loads(text) if text else {}
    except (OSError, ValueError):
        return {}
