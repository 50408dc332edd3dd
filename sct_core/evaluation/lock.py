"""One run per output folder: `OutputLock(folder)` holds `folder/.vla-sct.lock` while a run writes
there, so a second `vla-sct eval` on the same `--out` is refused instead of writing duplicates.

The lock file is created atomically (`O_CREAT | O_EXCL`: of two processes exactly one succeeds) and
names its holder (pid, host, the process's start time, the command). A lock whose holder is dead
(`kill -9`, a crash, a reboot) is stale and taken over; the start time tells a live process that
reuses a dead holder's pid (common in containers) from the holder itself. Released on exit from
the `with` block, exception or not; a lock of another host is never taken over (its pid means
nothing here): the message says which file to delete.

    with OutputLock(out, command="eval"):
        ...  # write results
"""

from __future__ import annotations

import json
import os
import socket
import time
import uuid
from pathlib import Path

from sct_core.errors import VlaSctError

LOCK_NAME = ".vla-sct.lock"


class FolderLockedError(VlaSctError, RuntimeError):
    """The folder is held by another live run; the message names its pid and what to do."""

    exit_code = 1

    def __init__(self, message: str, pid: int | None):
        super().__init__(message)
        self.pid = pid


def _process_start(pid: int) -> str | None:
    """The process's start time in clock ticks since boot (Linux /proc), None where unknown."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return stat.rsplit(")", 1)[1].split()[19]  # field 22; the command name may hold spaces


def _alive(pid: int, start: str | None) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # another user's process: alive
    now = _process_start(pid)
    return start is None or now is None or now == start


class OutputLock:
    """Hold `folder/.vla-sct.lock` (see the module docstring); `FolderLockedError` if held."""

    def __init__(self, folder: str | os.PathLike, command: str = "vla-sct"):
        self.path = Path(folder) / LOCK_NAME
        self.command = command
        self._token: str | None = None
        self._made: list[Path] = []  # folders `acquire` created, removed again if left empty

    def __enter__(self) -> OutputLock:
        self.acquire()
        return self

    def __exit__(self, *exc) -> None:
        self.release()

    @property
    def held(self) -> bool:
        return self._token is not None

    def acquire(self) -> None:
        """Take the lock, taking over a stale one; `FolderLockedError` if a live run holds it."""
        if self.held:
            raise RuntimeError(f"{self.path} is already held by this OutputLock")
        missing = [p for p in (self.path.parent, *self.path.parent.parents) if not p.exists()]
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._made = missing  # deepest first
        for _ in range(10):  # each retry follows a stale lock removed (by us or a racing process)
            if self._create():
                return
            holder = self._read(self.path)
            if holder is None:
                continue  # removed between our create and our read: try again
            if self._is_live(holder):
                raise FolderLockedError(self._refusal(holder), holder.get("pid"))
            self._remove_stale(holder)
        raise FolderLockedError(f"could not take {self.path}: other runs keep taking it", None)

    def release(self) -> None:
        """Delete the lock file if it is still ours (idempotent)."""
        if self._token is None:
            return
        holder = self._read(self.path)
        if holder is not None and holder.get("token") == self._token:
            self.path.unlink(missing_ok=True)
        self._token = None
        for folder in self._made:  # a run stopped before writing anything leaves no empty --out
            try:
                folder.rmdir()  # only when empty
            except OSError:
                break
        self._made = []

    # --- internals ---------------------------------------------------------------------------
    def _create(self) -> bool:
        token = uuid.uuid4().hex
        info = {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "start": _process_start(os.getpid()),
            "command": self.command,
            "since": time.strftime("%Y-%m-%d %H:%M:%S"),
            "token": token,
        }
        try:
            fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            return False
        with os.fdopen(fd, "w") as f:
            f.write(json.dumps(info))
            f.flush()
            os.fsync(f.fileno())
        self._token = token
        return True

    @staticmethod
    def _read(path: Path) -> dict | None:
        """The holder's record; None if the file is gone; {} if it cannot be parsed even after
        the moment a holder needs to write it."""
        for _ in range(20):
            try:
                text = path.read_text()
            except FileNotFoundError:
                return None
            try:
                holder = json.loads(text)
                if isinstance(holder, dict) and isinstance(holder.get("pid"), int):
                    return holder
            except ValueError:
                pass
            time.sleep(0.05)  # created but not yet written by its holder
        return {}

    @staticmethod
    def _is_live(holder: dict) -> bool:
        if not holder or holder.get("host") != socket.gethostname():
            return True  # unreadable, or another machine's pid: never taken over
        return _alive(holder["pid"], holder.get("start"))

    def _refusal(self, holder: dict) -> str:
        if not holder:
            return (
                f"{self.path.parent} may be in use: its lock file {self.path} is unreadable;"
                " delete it if no run is writing there"
            )
        where = "" if holder.get("host") == socket.gethostname() else f" on host {holder.get('host')}"
        return (
            f"{self.path.parent} is in use by another run: pid {holder['pid']}{where}"
            f" ({holder.get('command', '?')}, since {holder.get('since', '?')}) holds {self.path};"
            " wait for it to finish or use another output folder"
            + ("" if not where else f" (delete {self.path} if that run is gone)")
        )

    def _remove_stale(self, holder: dict) -> None:
        """Delete the stale lock `holder`, never a live one a racing process created meanwhile:
        move the file aside, check it is still the stale one, else put it back."""
        aside = self.path.with_name(f"{LOCK_NAME}.{uuid.uuid4().hex}")
        try:
            os.rename(self.path, aside)
        except FileNotFoundError:
            return  # another process removed it first
        moved = self._read(aside)
        if moved is not None and moved.get("token") != holder.get("token"):
            try:
                os.link(aside, self.path)  # a racer's fresh lock: restore it (fails if retaken)
            except FileExistsError:
                pass
        aside.unlink(missing_ok=True)
