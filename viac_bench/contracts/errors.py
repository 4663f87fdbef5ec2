"""Errors a user or a plugin author sees. Each message is one line naming the bad value and the choices."""

from __future__ import annotations

import difflib
import errno
import re
from collections.abc import Iterable


class ViacError(Exception):
    """Base of every error viac-bench raises on purpose (the CLI prints it as one line, no traceback)."""


class UsageError(ViacError, ValueError):
    """Bad input from the user: an unknown name, a malformed flag, an out-of-range value (CLI exit 2)."""


class UnknownNameError(UsageError, KeyError):
    """A name that is not registered. The message lists the valid names and the close matches."""

    def __init__(self, kind: str, name: str, valid: Iterable[str], where: str = "") -> None:
        self.kind, self.name, self.valid = kind, name, sorted(set(valid))
        super().__init__(unknown_name_message(kind, name, self.valid, where))

    def __str__(self) -> str:  # KeyError would otherwise quote the message
        return str(self.args[0])


class RegistryError(ViacError):
    """A problem with what is installed: two packages claim one name, or a plugin fails to import."""


class DuplicateNameError(RegistryError):
    """The same name is registered by two packages (or twice at run time)."""


class PluginLoadError(RegistryError):
    """A plugin's entry point failed to import or returned the wrong kind of object."""


def unknown_name_message(kind: str, name: str, valid: Iterable[str], where: str = "") -> str:
    valid = sorted(set(valid))
    close = difflib.get_close_matches(name, valid, n=3, cutoff=0.6)
    if not close:  # short names inside long ids: 'cheetah' -> 'dmc/cheetah-run-v1'
        low = name.lower()
        close = [v for v in valid if low and low in v.lower()][:3]
    listed = ", ".join(valid) if valid else "(none registered)"
    msg = f"unknown {kind} {name!r}{' ' + where if where else ''}; valid: {listed}"
    if close:
        msg += f"; did you mean: {', '.join(close)}?"
    return msg


class FaultError(ViacError):
    """A fault of the machine or of a file, not of the input: a full disk, a store locked or damaged, the OS
    refusing a process. The CLI prints it as one line and exits with `exit_status` (1); nothing stored is
    lost, and the message says how to go on."""

    exit_status = 1


class MachineLimitError(FaultError):
    """The OS refused a new process or thread, or memory (a ulimit, the machine's memory): the machine's
    limit, never a plugin's failure to load."""


class Aborted(FaultError):
    """The user asked twice to stop (a second Ctrl-C or SIGTERM): active runs were ended at once."""

    exit_status = 130


_ANSI = re.compile(r"\x1b\[[0-9;?]*[ -/]*[@-~]")


def one_line(text: str, limit: int = 400) -> str:
    """`text` as one plain line: ANSI escape codes removed, its first non-empty line, at most `limit`
    characters. What a stored error message or a log line holds."""
    lines = [line.strip() for line in _ANSI.sub("", text).splitlines() if line.strip()]
    first = lines[0] if lines else ""
    return first if len(first) <= limit else first[: limit - 3] + "..."


def address_space_limit() -> int | None:
    """This process's address space limit in KiB (`ulimit -v`, RLIMIT_AS), or None where there is none."""
    try:
        # lazy: resource is POSIX-only; elsewhere there is no limit to read
        import resource
    except ImportError:
        return None
    soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    return None if soft == resource.RLIM_INFINITY else soft // 1024


def _out_of_memory(what: str) -> str:
    """`what` ran out, said with the address space limit when one is set: under `ulimit -v` a process runs out
    of address space long before the machine runs out of memory, and raising that limit is the fix."""
    kib = address_space_limit()
    if kib is None:
        return what
    return f"{what} under the process's address space limit (ulimit -v {kib}, RLIMIT_AS {kib:,} KiB)"


#: What the dynamic loader says when the OS refuses to map a shared library (glibc's ld.so: `mmap` failed,
#: ENOMEM, almost always an address space limit): the machine's limit, not a broken package.
_MAP_REFUSED = re.compile(
    r"([\w.+-]+\.so(?:\.[\w.]+)?): (?:failed to map segment from shared object|cannot allocate memory|"
    r"cannot map zero-fill pages)",
    re.I,
)


def machine_limit(exc: BaseException) -> str | None:
    """What limit of the machine `exc` reports (a process, a thread, memory, file descriptors, the OS refusing
    to map a shared library), or None when it is something else. Memory is named with the process's address
    space limit where one is set."""
    if isinstance(exc, MemoryError):
        return _out_of_memory("out of memory")
    if isinstance(exc, RuntimeError) and "can't start new thread" in str(exc):
        return "the OS refused a new thread"
    if isinstance(exc, (ImportError, OSError)):
        mapped = _MAP_REFUSED.search(str(exc))
        if mapped:
            return _out_of_memory(f"the OS refused to map the library {mapped.group(1)}")
    if isinstance(exc, OSError):
        if exc.errno == errno.EAGAIN:
            return "the OS refused a new process or thread (EAGAIN)"
        if exc.errno == errno.ENOMEM:
            return _out_of_memory("out of memory (ENOMEM)")
        if exc.errno in (errno.EMFILE, errno.ENFILE):
            return "too many open files"
    return None


def machine_limit_error(exc: BaseException, doing: str) -> MachineLimitError:
    """The one-line error for `exc` (a `machine_limit`) met while `doing` something."""
    why = machine_limit(exc) or type(exc).__name__
    return MachineLimitError(
        f"the machine's limit, while {doing}: {why} ({type(exc).__name__}: {one_line(str(exc))}); raise the "
        "limit (ulimit -u, ulimit -n, ulimit -v, memory) or run fewer workers; nothing stored was lost"
    )
