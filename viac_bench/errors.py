"""Errors a user or a plugin author sees. Each message is one line naming the bad value and the choices."""

from __future__ import annotations

import difflib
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
