"""One writer per folder: an advisory lock file (`fcntl.flock` on `FOLDER/.sosrl.lock`) held while a process writes.

`FolderLock(folder)` is taken before anything is written in the folder and released on every exit path
(normal end, exception, KeyboardInterrupt; a SIGTERM that the caller turns into KeyboardInterrupt). The
holder writes its host, pid, start time and command line into the lock file, so a second process is refused
with `FolderInUseError`: "result folder DIR is in use by host H pid P since T". The lock file is removed on
release (with the folder itself when the lock created it and nothing else was written), so a lock file that
is still there while its lock is free belongs to a holder that ended without releasing it (kill -9, a crash,
a lost node): the next process reports it (a warning naming that holder) and takes the lock over.

Why the release order is safe: the file is unlinked while its lock is held, and an acquirer that got the lock
checks that the path still names the file it locked (same inode), else it tries again; so two processes never
hold locks on two different files at one path.

A thread may take the lock of a folder it already holds (nested `with FolderLock(...)` blocks count; another
thread of the same process is refused like another process). Across
hosts the lock needs shared storage whose `flock` locks are seen by every node (NFSv4, or a cluster file
system mounted with flock support); where the file system does not support `flock` at all, a warning says
that concurrent writers are not detected and the work goes on unlocked.
"""

from __future__ import annotations

import contextlib
import datetime
import errno
import fcntl
import json
import logging
import os
import shlex
import socket
import sys
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path

log = logging.getLogger(__name__)

#: the lock file inside a locked folder
LOCK_NAME = ".sosrl.lock"
#: errors of a file system without flock support (the work goes on unlocked, with a warning)
_UNSUPPORTED = {errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOTSUP, errno.ENOSYS}
_MAX_COMMAND = 400  # characters of the holder's command line kept in the lock file


@dataclass(frozen=True)
class LockHolder:
    """Who holds a folder's lock: `host`, `pid`, `since` (local ISO 8601 time with offset) and `command`."""

    host: str
    pid: int
    since: str
    command: str = ""

    @classmethod
    def this_process(cls, command: str | None = None) -> LockHolder:
        """This process, now; `command` defaults to its command line."""
        since = datetime.datetime.now().astimezone().isoformat(timespec="seconds")
        if command is None:
            command = shlex.join(sys.argv) if sys.argv and sys.argv[0] else sys.executable
        return cls(socket.gethostname(), os.getpid(), since, command[:_MAX_COMMAND])

    @classmethod
    def parse(cls, text: str) -> LockHolder | None:
        """The holder a lock file names (None for an empty or unreadable file)."""
        try:
            data = json.loads(text)
            return cls(str(data["host"]), int(data["pid"]), str(data["since"]), str(data.get("command", "")))
        except (json.JSONDecodeError, KeyError, TypeError, ValueError):
            return None

    def describe(self) -> str:
        return f"host {self.host} pid {self.pid} since {self.since}"

    def running_here(self) -> bool | None:
        """Whether its pid exists on this host (None: it is on another host, which cannot be checked)."""
        if self.host != socket.gethostname():
            return None
        try:
            os.kill(self.pid, 0)
        except ProcessLookupError:
            return False
        except PermissionError:  # another user's process
            return True
        return True


class FolderInUseError(FileExistsError):
    """The folder's lock is held by another process (`holder`, None when its lock file names nobody yet)."""

    def __init__(self, folder: Path, holder: LockHolder | None, what: str = "result folder"):
        self.folder, self.holder, self.what = Path(folder), holder, what
        if holder is None:
            text = f"{what} {folder} is in use by another process (its lock file {LOCK_NAME} names no holder yet)"
        else:
            text = f"{what} {folder} is in use by {holder.describe()}"
            if holder.command:
                text += f" ({holder.command})"
            if holder.running_here() is False:
                text += (
                    f"; that process is gone but a process it started still holds the lock "
                    f"(`fuser {Path(folder) / LOCK_NAME}` names it): end that one first"
                )
        super().__init__(text + "; wait for it to finish or choose another --out")


# the locks this process holds: (pid, thread, resolved folder) -> [FolderLock, depth]; the pid keeps a forked
# child from believing it holds its parent's locks, the thread keeps two threads from sharing one
_HELD: dict[tuple[int, int, str], list] = {}
_HELD_GUARD = threading.Lock()


class FolderLock:
    """The exclusive lock of `folder` for this process (see the module docstring); a context manager.

    `wait`: seconds to wait for a held lock before raising FolderInUseError (0: refuse at once, the
    default; None: wait as long as it takes, logging once whom it waits for). `what` names the folder in
    messages ("result folder", "reproduction folder", ...). `command` says what holds it in the lock file
    (default: this process's command line). `stale` is the holder whose lock was taken over, None when the
    lock file was new. Raises FileExistsError when `folder` exists and is not a folder.
    """

    def __init__(
        self,
        folder: str | Path,
        what: str = "result folder",
        wait: float | None = 0.0,
        poll_s: float = 0.1,
        command: str | None = None,
    ):
        self.folder = Path(folder)
        self.command = command
        self.path = self.folder / LOCK_NAME
        self.what = what
        self.wait = wait
        self.poll_s = poll_s
        self.holder: LockHolder | None = None
        self.stale: LockHolder | None = None
        self._fd: int | None = None
        self._created: list[Path] = []
        self._key: tuple[int, int, str] | None = None

    # -- taking and releasing -------------------------------------------------------------------------
    def acquire(self) -> FolderLock:
        if self.folder.exists() and not self.folder.is_dir():
            raise FileExistsError(f"{self.what} {self.folder} exists and is not a folder; choose another --out")
        self._key = (os.getpid(), threading.get_ident(), str(self.folder.resolve()))
        with _HELD_GUARD:
            entry = _HELD.get(self._key)
            if entry is not None:  # this process holds it already: a nested block
                entry[1] += 1
                self.holder = entry[0].holder
                return self
        deadline = None if self.wait is None else time.monotonic() + self.wait
        announced = False
        try:
            while True:
                taken, holder = self._try_lock()
                if taken:
                    break
                if deadline is not None and time.monotonic() >= deadline:
                    raise FolderInUseError(self.folder, holder, self.what)
                if not announced:
                    who = holder.describe() if holder is not None else "another process"
                    log.info("waiting for %s %s: in use by %s", self.what, self.folder, who)
                    announced = True
                time.sleep(self.poll_s)
        except BaseException:  # refused, or interrupted while waiting: nothing held, nothing left behind
            self._key = None
            self._close()
            raise
        with _HELD_GUARD:
            _HELD[self._key] = [self, 1]
        return self

    def release(self) -> None:
        if self._key is None:
            return
        with _HELD_GUARD:
            entry = _HELD.get(self._key)
            if entry is not None and entry[0] is not self:  # a nested block of the outer holder
                entry[1] -= 1
                self._key = None
                return
            _HELD.pop(self._key, None)
        self._key = None
        self._close()

    def _close(self) -> None:
        if self._fd is not None:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self.path)  # while the lock is held (see the module docstring)
            os.close(self._fd)
            self._fd = None
        self._remove_created()

    def __enter__(self) -> FolderLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()

    # -- inside ---------------------------------------------------------------------------------------
    def _make_folder(self) -> None:
        missing = []
        for p in (self.folder, *self.folder.parents):
            if p.exists():
                break
            missing.append(p)
        self.folder.mkdir(parents=True, exist_ok=True)
        self._created += [p for p in missing if p not in self._created]

    def _remove_created(self) -> None:
        """The folders the lock created, when nothing else was written into them (deepest first)."""
        for p in sorted(self._created, key=lambda q: len(q.parts), reverse=True):
            with contextlib.suppress(OSError):
                p.rmdir()
        self._created = []

    def _try_lock(self) -> tuple[bool, LockHolder | None]:
        """`(True, None)` when the lock is taken, else `(False, the holder its file names or None)`."""
        while True:
            self._make_folder()
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
            except FileNotFoundError:  # a releasing holder removed the folder it had created: again
                continue
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = _read_holder(fd)
                os.close(fd)
                return False, holder
            except OSError as err:
                os.close(fd)
                if err.errno not in _UNSUPPORTED:
                    raise
                log.warning(
                    "cannot lock %s %s (%s): its file system does not support flock, so a second process "
                    "writing into it at the same time is not detected",
                    self.what,
                    self.folder,
                    err,
                )
                self.holder = LockHolder.this_process(self.command)
                return True, None
            try:
                same = os.stat(self.path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if not same:  # the file was released and removed between open and flock: lock the new one
                os.close(fd)
                continue
            self._fd = fd
            self._claim(fd)
            return True, None

    def _claim(self, fd: int) -> None:
        """Report a stale holder named in the file just locked (`fd`), then write this process into it."""
        previous = LockHolder.parse(_read_text(fd))
        if previous is not None:
            here = previous.running_here()
            gone = " (that process no longer exists)" if here is False else ""
            log.warning(
                "%s %s: taking over the stale lock of %s: it ended without releasing it%s",
                self.what,
                self.folder,
                previous.describe(),
                gone,
            )
            self.stale = previous
        self.holder = LockHolder.this_process(self.command)
        data = json.dumps(asdict(self.holder)).encode()
        os.ftruncate(fd, 0)
        os.pwrite(fd, data, 0)
        os.fsync(fd)


def _read_text(fd: int) -> str:
    return os.pread(fd, 1 << 16, 0).decode(errors="replace")


def _read_holder(fd: int, tries: int = 10, pause_s: float = 0.02) -> LockHolder | None:
    """The holder named in a held lock file; it may be writing it right now, so a few tries."""
    for _ in range(tries):
        holder = LockHolder.parse(_read_text(fd))
        if holder is not None:
            return holder
        time.sleep(pause_s)
    return None
