"""The checkpoint folder of a `viac-bench run`: checked before anything is created, held by one driver.

A run's checkpoint is named by its run key alone (`viac_bench.run.plan.checkpoint_path`), so two drivers
that share a folder (two stores in one folder keep their default `checkpoints/` side by side) and plan the
same run would resume each other's checkpoints, and the store of each would hold a mix of both runs. The
driver therefore holds an exclusive `flock` on the folder's `.lock` file for as long as it runs, as it
holds one on its store file; a second driver is refused in one line that names the first one's store.

Torch-free: the driver imports it.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
from collections.abc import Iterator
from pathlib import Path

from viac_bench.contracts.errors import UsageError
from viac_bench.results.files import lock_holder

LOCK_NAME = ".lock"


def check(folder: Path, given: bool = True) -> None:
    """A folder `run` can create and write, checked before the store is created: a file of that name, a
    file among its parents, or a read-only first existing parent is one `UsageError` (exit 2). The default
    folder, beside the store (`given` False), is checked for a file of its name only: its parents are the
    store's, whose own check, next, names what is wrong with them."""
    if folder.exists() and not folder.is_dir():
        raise UsageError(
            f"--checkpoint-dir {str(folder)!r} is a file; give a folder (it is created if missing)"
        )
    if not given:
        return
    existing = folder
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise UsageError(
            f"--checkpoint-dir {str(folder)!r} cannot be created: {str(existing)!r} is a file; give a folder"
        )
    if not os.access(existing, os.W_OK | os.X_OK):
        raise UsageError(
            f"--checkpoint-dir {str(folder)!r} is not writable ({str(existing)!r} is read-only); give a "
            "folder this user can write"
        )


@contextlib.contextmanager
def hold(folder: Path, store: Path) -> Iterator[None]:
    """Hold the folder for this driver until the block ends (created if missing). Another driver holding
    it is one `UsageError` naming that driver's pid and store. The `.lock` file is removed when the block
    ends, so a finished run leaves its folder as it found it."""
    lock = folder / LOCK_NAME
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"cannot create the checkpoint folder {str(folder)!r}: {exc}") from exc
    while True:
        try:
            fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise UsageError(f"cannot write in the checkpoint folder {str(folder)!r}: {exc}") from exc
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = lock_holder(os.fstat(fd))
            other = os.pread(fd, 4096, 0).decode("utf-8", "replace").strip() or "?"
            os.close(fd)
            raise UsageError(
                f"the checkpoint folder {str(folder)!r} is in use by another viac-bench run (pid "
                f"{holder or '?'}, store {other!r}); give this run a --checkpoint-dir of its own"
            ) from None
        # The holder before us removes the file as it lets go: a lock taken on the removed file holds
        # nothing, so it counts only while the name still leads to the locked file.
        try:
            same = os.stat(lock).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, str(store.resolve()).encode(), 0)  # for the message a second driver prints
        yield
    finally:
        with contextlib.suppress(OSError):
            lock.unlink()  # still holding the lock: no other driver is between its open and its check
        os.close(fd)
