"""Experiment files: `viac-bench run --config FILE.toml`, a benchmark campaign kept in git.

A file's keys are `run`'s flags without their leading dashes (`eval-every = 1000`; `eval_every` is the same
key), its values TOML's own: strings, integers and floats, `true` for a switch (`force = true`), lists for
the flags that take several values (`tasks`, `agents`, `track`; `seed-list` takes a list of integers or the
flag's comma-separated string). `task-budget` takes the flag's strings or a table by task:

    [task-budget]
    FetchReach = { steps = 10000, eval-every = 1000 }

The file is turned into the flags' tokens and parsed by a parser with the very arguments of `run`, so a bad
value gets the check (and the message) the flag would; the command line then overrides the file key by key
(`viac_bench.cli.run.resolve_args`).
"""

from __future__ import annotations

import argparse
import difflib
import json
import re
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any, NoReturn

from viac_bench.errors import UsageError

#: Flags that take no value: `true` gives the flag, `false` leaves it out.
SWITCHES = frozenset({"force", "no_probe", "keep_checkpoints"})
#: Flags that take several values: `nargs="+"` ones get one flag then the values, repeatable ones (`append`)
#: the flag before each value.
MANY = {"tasks": "nargs", "agents": "nargs", "track": "append", "task_budget": "append"}
#: Destinations of `run`'s parser that are not options of a campaign.
NOT_KEYS = frozenset({"config", "func"})


class _FileParser(argparse.ArgumentParser):
    """`run`'s arguments, raising a UsageError (the caller names the file) instead of exiting."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(message)


def key_name(dest: str) -> str:
    return dest.replace("_", "-")


def read(
    path: str | Path, add_arguments: Callable[[argparse.ArgumentParser], None]
) -> tuple[dict[str, Any], dict[str, Any]]:
    """The values an experiment file sets, by destination of `run`'s parser: as the flags would set them
    (checked by that parser), and as the file spells them. A missing file, bad TOML, an unknown key or a bad
    value is a one-line UsageError naming the file and the key."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError:
        raise UsageError(f"--config {str(path)!r}: no such file") from None
    except OSError as exc:
        raise UsageError(f"--config {str(path)!r}: cannot read it ({exc.strerror})") from None
    except tomllib.TOMLDecodeError as exc:
        raise UsageError(f"{path}: not valid TOML: {exc}") from None
    parser = _FileParser(prog="viac-bench run", add_help=False)
    add_arguments(parser)
    dests = {d for d in vars(parser.parse_args([])) if d not in NOT_KEYS}
    valid = sorted(key_name(d) for d in dests)
    given: dict[str, str] = {}
    raw: dict[str, Any] = {}
    tokens: list[str] = []
    for key, value in data.items():
        dest = key.replace("-", "_")
        if dest not in dests:
            close = difflib.get_close_matches(key_name(dest), valid, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise UsageError(f"{path}: unknown key {key!r}{hint}; valid: {', '.join(valid)}")
        if dest in given:
            raise UsageError(f"{path}: {given[dest]!r} and {key!r} are the same key")
        given[dest], raw[dest] = key, value
        tokens += _tokens(path, key, dest, value)
    try:
        parsed = vars(parser.parse_args(tokens))
    except UsageError as exc:  # argparse's own words, naming keys instead of flags
        message = re.sub(r"argument --([\w-]+)", r"key \1", str(exc))
        raise UsageError(f"{path}: {message}") from None
    return {dest: parsed[dest] for dest in given}, raw


def _tokens(path: Path, key: str, dest: str, value: Any) -> list[str]:
    """The command-line tokens that say what `key = value` says."""
    flag = "--" + key_name(dest)

    def bad(expected: str) -> NoReturn:
        raise UsageError(f"{path}: {key} = {as_toml(value)}: expected {expected}")

    def scalar(v: Any) -> str:
        if isinstance(v, bool) or not isinstance(v, str | int | float):
            bad("a string or a number" if dest not in MANY else "a list of strings")
        return str(v)

    if dest in SWITCHES:
        if not isinstance(value, bool):
            bad("true or false")
        return [flag] if value else []
    if dest == "task_budget" and isinstance(value, dict):  # [task-budget] FetchReach = { steps = 10000 }
        tokens: list[str] = []
        for task, fields in value.items():
            if not (isinstance(fields, dict) and fields and all(_is_int(v) for v in fields.values())):
                bad("a table by task of integer budget fields, e.g. FetchReach = { steps = 10000 }")
            tokens += [flag, f"{task}:" + ",".join(f"{k}={v}" for k, v in fields.items())]
        return tokens
    if dest == "seed_list" and isinstance(value, list):
        if not value or not all(_is_int(s) for s in value):
            bad("a list of integers (seeds), e.g. [0, 1, 2]")
        return [f"{flag}={','.join(str(s) for s in value)}"]
    if dest in MANY:
        items = value if isinstance(value, list) else [value]
        if not items:
            bad("a list of one value or more")
        values = [scalar(v) for v in items]
        if MANY[dest] == "append":
            return [t for v in values for t in (flag, v)]
        return [flag, *values]
    return [f"{flag}={scalar(value)}"]


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def as_toml(value: Any) -> str:
    """A value as a TOML file spells it (strings quoted, true/false, lists in brackets)."""
    return json.dumps(value)


def blame(message: str, origin: dict[str, Any], path: str | Path) -> str:
    """`message` (a check's error that names a flag, e.g. `--steps must be > 0, got -5`) with where the value
    came from when the experiment file set it: `... (set in FILE: steps = -5)`."""
    for match in re.finditer(r"--([a-z][\w-]*)", message):
        dest = match.group(1).replace("-", "_")
        if dest in origin:
            return f"{message} (set in {path}: {key_name(dest)} = {as_toml(origin[dest])})"
    return message
