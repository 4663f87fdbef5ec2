"""The store as a file: the checks of its path, the one-writer lock, opening it, and SQLite's errors.

- One writer: a writing `Store` holds an exclusive `flock` on the store file itself (`lock_writer`), so
  every path to it (a symlink, a hard link, a bind mount) meets the same lock; a second writer is refused in
  one line naming the pid that holds it (`lock_holder`). The lock is taken before SQLite opens the file and
  released after SQLite closed it: closing any other descriptor of the file would drop SQLite's own POSIX
  locks.
- A store name is always a path, never a SQLite URI (`file_uri`).
- Readers never write: `connect_read_only` opens `mode=ro`, or `immutable` for a WAL store in a read-only
  folder whose WAL was checkpointed.
- SQLite's errors become one `FaultError` line that names the store and says how to go on (`fault`).
"""

from __future__ import annotations

import fcntl
import math
import os
import sqlite3
import stat
from pathlib import Path
from typing import TYPE_CHECKING

from viac_bench.contracts.errors import FaultError, UsageError, one_line

if TYPE_CHECKING:
    from viac_bench.results.rows import RunRow

#: Seconds a write waits for a write lock that another process holds (retrying with backoff) before the
#: store reports a fault; `VIAC_BENCH_STORE_TIMEOUT` overrides it.
LOCK_TIMEOUT = 300.0
TIMEOUT_VAR = "VIAC_BENCH_STORE_TIMEOUT"


def store_timeout() -> float:
    """`LOCK_TIMEOUT`, or `VIAC_BENCH_STORE_TIMEOUT` (seconds) when set; a bad value is a `UsageError`."""
    raw = os.environ.get(TIMEOUT_VAR)
    if raw is None:
        return LOCK_TIMEOUT
    try:
        value = float(raw)
    except ValueError:
        value = float("nan")
    if not math.isfinite(value) or value < 0:
        raise UsageError(f"{TIMEOUT_VAR}={raw!r} must be a number of seconds >= 0, e.g. {LOCK_TIMEOUT:g}")
    return value


def check_path(path: Path, *, create: bool) -> None:
    """Refuse, in one line, a path that cannot be a store: a folder, a device, a file of another format, a
    missing file (unless `create`, which makes the folder)."""
    where = str(path)
    if path.is_dir():
        raise UsageError(f"store path {where!r} is a directory; give a file such as results.db")
    if not path.exists():
        if not create:
            raise UsageError(f"no store at {where!r}; `viac-bench run` creates it")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UsageError(f"cannot create the store's folder {str(path.parent)!r}: {exc}") from exc
        return
    if not stat.S_ISREG(path.stat().st_mode):
        raise UsageError(
            f"store path {where!r} is not a regular file (a device?); give a file such as results.db"
        )
    try:
        with path.open("rb") as f:
            head = f.read(16)
    except OSError as exc:
        raise UsageError(f"cannot read the store {where!r}: {exc}") from exc
    if head not in (b"SQLite format 3\x00", b""):
        raise UsageError(f"{where!r} is not a SQLite store (refusing to touch it)")


def read_only_reason(path: Path) -> str | None:
    """Why a writer could not write the store at `path` (None: it can): a read-only file system, file or
    folder (SQLite writes its `-wal` and `-shm` beside the store)."""
    folder = path.parent
    try:
        if os.statvfs(folder).f_flag & os.ST_RDONLY:
            return "its file system is mounted read-only"
    except OSError:
        return None
    if path.exists() and not os.access(path, os.W_OK):
        return "the file is read-only"
    if not os.access(folder, os.W_OK):
        return "its folder is read-only"
    return None


def lock_writer(path: Path) -> int:
    """Take the one-writer lock: an exclusive `flock` on the store file itself (created empty if missing),
    so that every path to the same file meets it. Returns the descriptor that holds it."""
    why = read_only_reason(path)
    if why is not None:
        raise UsageError(
            f"the store {str(path)!r} is read-only ({why}); `viac-bench run` writes it: give a writable "
            "--store (read commands work as they are; `viac-bench backup` copies it)"
        )
    try:
        fd = os.open(path, os.O_RDONLY | (0 if path.exists() else os.O_CREAT), 0o644)
    except OSError as exc:
        raise UsageError(f"cannot open the store {str(path)!r}: {exc}") from exc
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError as exc:
        holder = lock_holder(os.fstat(fd))
        os.close(fd)
        raise UsageError(
            f"another viac-bench run (pid {holder or '?'}) is using the store {str(path)!r}"
            " (one writer per store file, whatever path or link names it)"
        ) from exc
    return fd


def lock_holder(st: os.stat_result) -> int | None:
    """The pid that holds a `flock` on the file `st` describes (Linux' /proc/locks), or None."""
    try:
        lines = Path("/proc/locks").read_text().splitlines()
    except OSError:
        return None
    for line in lines:
        fields = line.split()
        if len(fields) < 6 or fields[1] != "FLOCK":  # "N: -> FLOCK ..." lines are waiters, not holders
            continue
        try:
            major, minor, inode = fields[5].split(":")
            if (int(major, 16), int(minor, 16), int(inode)) == (
                os.major(st.st_dev),
                os.minor(st.st_dev),
                st.st_ino,
            ):
                return int(fields[4])
        except ValueError:
            continue
    return None


def status_now(run: RunRow, writer: bool) -> str:
    """A stored run's status as it stands now: a run stored as running whose driver is gone (no `writer`
    holds the store, `writer_active`) was interrupted, and resumes at the next `viac-bench run`. A run
    stored as interrupted that never started (no start time) is pending: drivers before commit 37882ca
    stored every run of their plan as interrupted when they stopped, those they had not started too."""
    if run.status == "interrupted" and run.started_at is None:
        return "pending"
    return "interrupted" if run.status == "running" and not writer else run.status


def writer_active(path: str | Path) -> bool:
    """Whether a writer (a `viac-bench run`) holds the store at `path` now: read from /proc/locks, which
    takes no lock; elsewhere a shared `flock` is tried and released, so call it with no SQLite connection to
    the file open in this process (closing a descriptor of the file drops this process's POSIX locks)."""
    try:
        st = os.stat(path)
    except OSError:
        return False
    if Path("/proc/locks").exists():
        return lock_holder(st) is not None
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    finally:
        os.close(fd)
    return False


def file_uri(path: Path, query: str = "") -> str:
    """The SQLite URI of the file at `path`, which is always a path: this SQLite is built with URI names
    on (SQLITE_USE_URI), so a bare name starting with `file:` (`file:r.db?mode=memory`) would otherwise be
    read as a URI, opening another file than the one locked and checked, or none at all. The resolved
    path, percent-encoded (`?`, `#` and `%` in a name are the file's), names exactly that file."""
    uri = path.resolve().as_uri()
    return f"{uri}?{query}" if query else uri


def connect_read_only(path: Path) -> sqlite3.Connection:
    """`mode=ro`: SQLite writes nothing (no journal, no -shm unless a writer made one). A WAL store in a
    folder this process cannot write, with no `-wal` beside it (a writer checkpointed it on close), cannot
    open its `-shm`: it is opened `immutable`, which is exact since no WAL holds anything more."""
    try:
        db = sqlite3.connect(file_uri(path, "mode=ro"), uri=True, isolation_level=None)
        db.execute("PRAGMA user_version").fetchone()
        return db
    except sqlite3.OperationalError as exc:
        wal = path.with_name(path.name + "-wal")
        if getattr(exc, "sqlite_errorname", "") != "SQLITE_CANTOPEN" or wal.exists():
            raise fault(path, exc, 0.0) from exc
    except sqlite3.Error as exc:
        raise fault(path, exc, 0.0) from exc
    try:
        return sqlite3.connect(file_uri(path, "immutable=1"), uri=True, isolation_level=None)
    except sqlite3.Error as exc:
        raise fault(path, exc, 0.0) from exc


def fault(path: Path, exc: sqlite3.Error, lock_timeout: float) -> FaultError:
    """SQLite's error as one line that names the store, says what happened to what is stored and how to
    go on."""
    where = str(path)
    name = getattr(exc, "sqlite_errorname", "") or ""
    msg = one_line(str(exc))
    if name.startswith("SQLITE_FULL") or "disk is full" in msg:
        return FaultError(
            f"the disk holding the store {where!r} is full ({msg}); what was stored before is intact: free "
            "space and rerun `viac-bench run` to resume"
        )
    if name.startswith(("SQLITE_BUSY", "SQLITE_LOCKED")) or "locked" in msg:
        return FaultError(
            f"the store {where!r} stayed locked by another process for {lock_timeout:g} s ({msg}: a sqlite3 "
            f"shell or another program holding a write transaction?); nothing stored was lost: end that "
            f"transaction and rerun to resume ({TIMEOUT_VAR} sets the wait)"
        )
    if name.startswith(("SQLITE_CORRUPT", "SQLITE_NOTADB")) or "malformed" in msg:
        return FaultError(
            f"the store {where!r} is damaged ({msg}); nothing more was written to it: restore it from a copy "
            f"(`viac-bench backup` makes one) or salvage it with `sqlite3 {where} .recover`"
        )
    if name.startswith("SQLITE_READONLY"):
        return FaultError(f"the store {where!r} cannot be written ({msg}); give a writable --store")
    if name.startswith("SQLITE_CANTOPEN"):
        return FaultError(f"cannot open the store {where!r} ({msg}): its folder or its -wal/-shm files?")
    return FaultError(f"the store {where!r}: {type(exc).__name__}: {msg}")
