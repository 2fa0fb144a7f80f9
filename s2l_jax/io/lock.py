"""One process at a time per run folder: a lock file created exclusively, naming its holder.

    with FolderLock(run_dir, "pipeline"):
        ...  # a second pipeline (or train run) on run_dir raises LockHeld, naming this one

The lock is ``<folder>/LOCK``, created with O_CREAT | O_EXCL (atomic on local file systems) and holding
{"pid", "host", "started", "command"} as JSON. A lock whose holder ran on this host and whose process is
gone (killed with -9, say) is stale: it is taken over, and the taker says so. A lock from another host
cannot be checked from here; its error says how to remove it once that process is known to be gone.
Standard library only.
"""

from __future__ import annotations

import datetime
import json
import os
import socket
import sys
import time
import uuid
from pathlib import Path
from typing import Any

LOCK_FILE = "LOCK"
EMPTY_GRACE_S = 2.0  # a lock file still without its body after this long was left by a killed holder


class LockHeld(RuntimeError):
    """Another live process holds a folder (a run folder's LOCK, or a replay store's writer lock)."""


def _alive(pid: int) -> bool:
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process: alive
        return True
    return True


def _describe(holder: dict[str, Any]) -> str:
    what = holder.get("command") or "a process"
    return f"{what} (pid {holder.get('pid', '?')} on {holder.get('host', '?')}, started {holder.get('started', '?')})"


def read_holder(path: str | os.PathLike) -> dict[str, Any] | None:
    """The holder recorded in lock file `path`: its JSON object, {} for an empty or unreadable body (a
    holder killed between creating and writing it), None if there is no lock file."""
    try:
        text = Path(path).read_text()
    except FileNotFoundError:
        return None
    except OSError:
        return {}
    try:
        out = json.loads(text)
    except json.JSONDecodeError:
        return {}
    return out if isinstance(out, dict) else {}


def is_stale(holder: dict[str, Any], host: str | None = None) -> bool:
    """Whether a lock's holder is known to be gone: it ran on this host and its pid is not running.
    An empty holder (no body, see `read_holder`) has no pid to check: `FolderLock` judges it by age."""
    host = host or socket.gethostname()
    if holder.get("host") != host:
        return False
    try:
        return not _alive(int(holder.get("pid", -1)))
    except (TypeError, ValueError):
        return True


def _age(path: Path) -> float:
    try:
        return time.time() - path.stat().st_mtime
    except FileNotFoundError:
        return 0.0


class FolderLock:
    """An exclusive lock on `folder` (created if missing) for the `command` named in errors.

    `acquire` raises LockHeld naming the live holder; a stale lock (see `is_stale`) is replaced and
    `took_over` holds its holder. Re-entrant use in one process is an error like any other holder."""

    def __init__(self, folder: str | os.PathLike, command: str = "", log=None):
        self.folder = Path(folder)
        self.path = self.folder / LOCK_FILE
        self.command = command or " ".join(Path(a).name if i == 0 else a for i, a in enumerate(sys.argv[:2]))
        self.took_over: dict[str, Any] | None = None
        self._body: str | None = None
        self._made: list[Path] = []
        self._log = log if log is not None else (lambda msg: print(msg, file=sys.stderr))

    def acquire(self) -> FolderLock:
        # the folders made for the lock are removed with it when nothing else was put there (a refused run
        # leaves no trace)
        self._made = [p for p in (self.folder, *self.folder.parents) if not p.exists()]
        self.folder.mkdir(parents=True, exist_ok=True)
        me = {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "started": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
            "command": self.command,
        }
        body = json.dumps(me)
        for _ in range(int(2 * EMPTY_GRACE_S / 0.05)):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                holder = read_holder(self.path)
                if holder is None:  # released between our attempt and the read: try again
                    continue
                if not holder:  # no body yet: a holder between creating and writing it, or one killed there
                    if _age(self.path) < EMPTY_GRACE_S:
                        time.sleep(0.05)
                        continue
                elif not is_stale(holder, me["host"]):
                    raise LockHeld(
                        f"{self.folder} is in use by {_describe(holder)}; wait for it to finish, or pass "
                        f"another --out (if that process is gone, delete {self.path})"
                    ) from None
                if self._remove_stale(holder):
                    self.took_over = holder
                continue
            with os.fdopen(fd, "w") as f:
                f.write(body)
            self._body = body
            if self.took_over is not None:
                self._log(
                    f"{self.folder}: taking over the lock of {_describe(self.took_over)}, which is gone"
                )
            return self
        self._remove_made()
        raise LockHeld(f"{self.folder}: could not take its lock {self.path} (other processes keep taking it)")

    def _remove_stale(self, holder: dict[str, Any]) -> bool:
        """Moves the stale lock aside and deletes it, unless another process replaced it meanwhile (then
        it is put back). True if this call removed the stale lock."""
        aside = self.path.with_name(f"{LOCK_FILE}.stale.{uuid.uuid4().hex}")
        try:
            os.rename(self.path, aside)
        except FileNotFoundError:
            return False
        if read_holder(aside) == holder:
            os.unlink(aside)
            return True
        try:  # a live holder's lock moved by mistake: back, unless yet another one was created
            os.link(aside, self.path)
        except FileExistsError:
            pass
        os.unlink(aside)
        return False

    def release(self) -> None:
        if self._body is None:
            return
        try:
            if self.path.read_text() == self._body:  # only our own lock
                os.unlink(self.path)
        except FileNotFoundError:
            pass
        self._body = None
        self._remove_made()

    def _remove_made(self) -> None:
        for p in self._made:  # deepest first
            try:
                p.rmdir()
            except OSError:  # not empty (the run's work), or gone
                break
        self._made = []

    @property
    def held(self) -> bool:
        return self._body is not None

    def __enter__(self) -> FolderLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()
