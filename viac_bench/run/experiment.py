"""Experiment files: `viac-bench run --config FILE.toml`, a benchmark campaign kept in git.

A file's keys are `run`'s flags without their leading dashes (`eval-every = 1000`; `eval_every` is the same
key), its values TOML's own: strings, integers and floats, `true` for a switch (`force = true`), lists for
the flags that take several values (`tasks`, `agents`, `track`; `seed-list` takes a list of integers or the
flag's comma-separated string). `task-budget` takes the flag's strings or a table by task:

    [task-budget]
    FetchReach = { steps = 10000, eval-every = 1000 }

The file is turned into the flags' tokens and parsed by a parser with the very arguments of `run`, so a bad
value gets the check (and the message) the flag would. Its values, by the flags' destinations, make a
`viac_bench.run.request.RunRequest` as the command line's do; the command line overrides the file key by
key (`RunRequest.layered`).

One table is not a flag: `[analysis]`, the board's analysis declared before its runs start (its confirmatory
comparisons; every other test of the board is exploratory):

    [analysis]
    metric = "final"          # each seed's score: the mean of its last `last-k` evaluations
    last-k = 5
    normalize = "reference"   # each task's fixed normalizer (or "paper": min-max over the comparison)
    aggregate = "iqm"         # over tasks x seeds: iqm, mean or median
    comparisons = [["td3+expectile", "td3"], ["sac+expectile", "sac"]]   # [agent, its baseline]
    alpha = 0.05
    correction = "holm"       # over the family of every comparison x task (or "bh", "none")

`read_analysis` checks it; `run` also checks that each comparison's agents are in the plan.
"""

from __future__ import annotations

import argparse
import datetime
import difflib
import json
import math
import re
import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NoReturn

from viac_bench.contracts.errors import UsageError
from viac_bench.core import agentspec

#: Flags that take no value: `true` gives the flag, `false` leaves it out.
SWITCHES = frozenset({"force", "no_probe", "keep_checkpoints"})
#: Flags that take several values: `nargs="+"` ones get one flag then the values, repeatable ones (`append`)
#: the flag before each value.
MANY = {"tasks": "nargs", "agents": "nargs", "track": "append", "task_budget": "append"}
#: Destinations of `run`'s parser that are not options of a campaign.
NOT_KEYS = frozenset({"config", "func", "dry_run", "yes"})  # what one invocation asks, not the campaign
#: The table of an experiment file that declares its analysis rather than a flag.
ANALYSIS = "analysis"
METRICS = ("final",)
NORMALIZE = ("reference", "paper")
AGGREGATES = ("iqm", "mean", "median")
CORRECTIONS = ("holm", "bh", "none")


@dataclass(frozen=True)
class Analysis:
    """A board's analysis as its experiment file declares it, before its runs: the primary metric and the
    planned comparisons, tested per task and corrected over their family (every comparison x task)."""

    comparisons: tuple[tuple[str, str], ...]
    """(agent, baseline) pairs, as the file spells the specs; `run` canonicalizes and checks them."""
    metric: str = "final"
    """`final`: each seed's score is the mean of its last `last_k` evaluations."""
    last_k: int = 5
    normalize: str = "reference"
    """`reference`: each task's fixed normalizer; `paper`: min-max over every final score compared."""
    aggregate: str = "iqm"
    """The score over tasks x seeds: `iqm` (interquartile mean), `mean` or `median`."""
    alpha: float = 0.05
    correction: str = "holm"
    """Over the family of every comparison x task: `holm` (Holm-Bonferroni), `bh` (Benjamini-Hochberg) or
    `none`."""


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
    data = _load(path)
    parser = _FileParser(prog="viac-bench run", add_help=False)
    add_arguments(parser)
    dests = {d for d in vars(parser.parse_args([])) if d not in NOT_KEYS}
    valid = sorted(key_name(d) for d in dests)
    given: dict[str, str] = {}
    raw: dict[str, Any] = {}
    tokens: list[str] = []
    for key, value in data.items():
        if key == ANALYSIS:  # checked here, so a bad table stops a run before it starts
            check_comparisons(path, parse_analysis(path, value), data.get("agents"))
            continue
        dest = key.replace("-", "_")
        if dest not in dests:
            close = difflib.get_close_matches(key_name(dest), valid, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise UsageError(
                f"{path}: unknown key {key!r}{hint}; valid: {', '.join(valid)} (and the table [analysis])"
            )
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


def read_analysis(path: str | Path) -> Analysis | None:
    """The `[analysis]` table of the experiment file at `path`, checked; None where it declares none."""
    path = Path(path)
    data = _load(path)
    return parse_analysis(path, data[ANALYSIS]) if ANALYSIS in data else None


def _load(path: Path) -> dict[str, Any]:
    """The experiment file's TOML; a missing, unreadable or malformed file is a one-line UsageError."""
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise UsageError(f"--config {str(path)!r}: no such file") from None
    except OSError as exc:
        raise UsageError(f"--config {str(path)!r}: cannot read it ({exc.strerror})") from None
    except tomllib.TOMLDecodeError as exc:
        raise UsageError(f"{path}: not valid TOML: {exc}") from None
    except UnicodeDecodeError as exc:  # TOML is UTF-8; tomllib decodes the bytes before it parses them
        raise UsageError(
            f"{path}: not UTF-8 (byte {exc.object[exc.start : exc.start + 1]!r} at offset {exc.start}); "
            "TOML files are UTF-8: save it as UTF-8"
        ) from None


def parse_analysis(path: Path, table: Any) -> Analysis:
    """`[analysis]` as an Analysis; a bad key or value is one UsageError naming the file, key and choices."""
    where = f"{path}: [analysis]"
    if not isinstance(table, dict):
        raise UsageError(
            f'{where} must be a table, e.g. [analysis] with comparisons = [["td3+expectile", "td3"]]'
        )
    fields = {"comparisons", "metric", "last_k", "normalize", "aggregate", "alpha", "correction"}
    values: dict[str, Any] = {}
    for key, value in table.items():
        dest = key.replace("-", "_")
        if dest not in fields:
            close = difflib.get_close_matches(key_name(dest), [key_name(f) for f in fields], n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            valid = ", ".join(sorted(key_name(f) for f in fields))
            raise UsageError(f"{where}: unknown key {key!r}{hint}; valid: {valid}")
        values[dest] = value

    def bad(key: str, expected: str) -> NoReturn:
        raise UsageError(f"{where}: {key_name(key)} = {as_toml(values[key])}: expected {expected}")

    pairs = values.get("comparisons")
    if pairs is None:
        raise UsageError(f'{where}: comparisons is required, e.g. comparisons = [["td3+expectile", "td3"]]')
    if not (
        isinstance(pairs, list)
        and pairs
        and all(
            isinstance(p, list) and len(p) == 2 and all(isinstance(a, str) and a for a in p) for p in pairs
        )
    ):
        bad(
            "comparisons", 'a list of [agent, baseline] pairs of agent specs, e.g. [["td3+expectile", "td3"]]'
        )
    for key, choices in (
        ("metric", METRICS),
        ("normalize", NORMALIZE),
        ("aggregate", AGGREGATES),
        ("correction", CORRECTIONS),
    ):
        if key in values and values[key] not in choices:
            bad(key, f"one of {', '.join(choices)}")
    if "last_k" in values and not (_is_int(values["last_k"]) and values["last_k"] >= 1):
        bad("last_k", "an integer >= 1")
    alpha = values.get("alpha", 0.05)
    if not (isinstance(alpha, int | float) and not isinstance(alpha, bool) and 0 < alpha < 1):
        bad("alpha", "a number in (0, 1)")
    values["comparisons"] = tuple((a, b) for a, b in pairs)
    values["alpha"] = float(alpha)
    return Analysis(**values)


def check_comparisons(path: Path, analysis: Analysis, agents: Any) -> None:
    """Each comparison's specs parse; where the file lists its `agents`, both sides are among them (as
    canonical specs, so `vi-td3` names `td3+expectile`)."""
    planned = None
    if isinstance(agents, list) and all(isinstance(a, str) for a in agents):
        planned = {agentspec.canonical(a): a for a in agents}
    for pair in analysis.comparisons:
        for spec in pair:
            try:
                canonical = agentspec.canonical(spec)
            except UsageError as exc:
                raise UsageError(f"{path}: [analysis] comparisons: {exc}") from None
            if planned is not None and canonical not in planned:
                raise UsageError(
                    f"{path}: [analysis] comparisons names {spec!r}, which is not one of the file's agents; "
                    f"valid: {', '.join(planned.values())}"
                )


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
    """A value as a TOML file spells it (strings quoted, true/false, nan and inf, dates as written, lists in
    brackets, inline tables in braces): what an error quotes from the file, whatever TOML type it has."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float) and not math.isfinite(value):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, datetime.date | datetime.time):  # TOML's dates and times (datetime is a date)
        return value.isoformat()
    if isinstance(value, list):
        return "[" + ", ".join(as_toml(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{k} = {as_toml(v)}" for k, v in value.items()) + " }"
    return json.dumps(value)


def blame(message: str, origin: dict[str, Any], path: str | Path) -> str:
    """`message` (a check's error that names a flag, e.g. `--steps must be > 0, got -5`) with where the value
    came from when the experiment file set it: `... (set in FILE: steps = -5)`."""
    for match in re.finditer(r"--([a-z][\w-]*)", message):
        dest = match.group(1).replace("-", "_")
        if dest in origin:
            return f"{message} (set in {path}: {key_name(dest)} = {as_toml(origin[dest])})"
    return message
