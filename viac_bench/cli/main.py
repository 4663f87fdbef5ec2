"""The `viac-bench` command line.

Every error a user can cause is one line on stderr and exit status 2, never a traceback; a fault of the
machine or of a file (a full disk, a locked or damaged store, the OS refusing a process) is one line and
exit status 1; a Ctrl-C outside a run's own handling, one line and 130. Each command has a
`configure(subparsers)` (listed in `CONFIGURES`) that adds its parser and sets `func` (args -> status).
"""

from __future__ import annotations

import argparse
import importlib.metadata as md
import importlib.util
import json
import sys
import warnings
from collections.abc import Callable, Sequence
from typing import Any, NoReturn

import viac_bench
from viac_bench.cli import leaderboard as cli_leaderboard
from viac_bench.cli import results as cli_results
from viac_bench.cli import run as cli_run
from viac_bench.cli.table import render_table
from viac_bench.contracts.errors import FaultError, UsageError, ViacError, machine_limit, machine_limit_error
from viac_bench.core import agentspec, registry


class _Parser(argparse.ArgumentParser):
    """argparse, but a bad flag is one line (not the usage block) and exit 2."""

    def error(self, message: str) -> NoReturn:
        sys.stderr.write(f"{self.prog}: error: {message} (see '{self.prog} --help')\n")
        raise SystemExit(2)


def _version_text() -> str:
    lines = [f"viac-bench {viac_bench.__version__} (python {sys.version.split()[0]})"]
    plugins: dict[str, str] = {}
    for group in registry.GROUPS.values():
        for ep in md.entry_points(group=group):
            if ep.dist is not None:
                plugins[ep.dist.name] = ep.dist.version
    lines += [f"  plugin {name} {version}" for name, version in sorted(plugins.items())]
    return "\n".join(lines)


# --- output helpers -------------------------------------------------------------------------------


def _emit(rows: list[dict[str, Any]], columns: Sequence[str], fmt: str) -> None:
    if fmt == "json":
        print(json.dumps(rows, indent=2, default=str))
    else:
        print(render_table(rows, columns) if rows else "(none)")


def _warn(msg: str) -> None:
    sys.stderr.write(f"viac-bench: warning: {msg}\n")


# --- list -----------------------------------------------------------------------------------------


def _import_status(modules: Sequence[str], check: bool, install: str) -> str:
    """'ok', or what is missing and how to install it.

    With `check`, really import (slower, but catches an installed-but-broken package)."""

    for m in modules:
        if importlib.util.find_spec(m.split(".")[0]) is None:
            return f"missing {m}" + (f": {install}" if install else "")
        if check:
            try:
                importlib.import_module(m)
            except Exception as exc:  # noqa: BLE001 - report any import failure as a status
                return f"broken {m}: {type(exc).__name__}: {exc}"
    return "ok"


def _doc_line(obj: Any) -> str:
    doc = getattr(obj, "description", None) or (obj.__doc__ or "")
    return doc.strip().splitlines()[0] if doc.strip() else ""


def _alias_rows() -> list[dict[str, Any]]:
    """`viac-bench list agents`' rows for the aliases (`viac_bench.core.agentspec.ALIASES`): what each
    stands for,
    its canonical spec, and whether its algorithm and operator are installed."""

    rows = []
    for name, alias in agentspec.ALIASES.items():
        try:
            status, spec = "ok", agentspec.canonical(name)
        except ViacError as exc:
            status, spec = f"error: {exc}", alias.expansion
        rows.append(
            {
                "name": name,
                "package": "viac-bench (alias)",
                "version": viac_bench.__version__,
                "status": status,
                "description": f"= {spec}: {alias.description}",
            }
        )
    return rows


def _cmd_list(args: argparse.Namespace) -> int:
    what: str = args.what
    if what in ("agents", "operators"):
        reg = registry.agents if what == "agents" else registry.operators
        if args.suite:
            raise UsageError(f"--suite applies to 'list suites' and 'list tasks', not to 'list {what}'")
        loaded, failed = reg.load_all()
        rows: list[dict[str, Any]] = []
        for name in reg.names():
            p = reg.entry(name).provider
            status = "ok" if name in loaded else f"error: {failed[name]}"
            rows.append(
                {
                    "name": name,
                    "package": p.package,
                    "version": p.version,
                    "status": status,
                    "description": _doc_line(loaded[name]) if name in loaded else "",
                }
            )
            for qualified, p, obj, status in _qualified_rows(reg, name):
                rows.append(
                    {
                        "name": qualified,
                        "package": p.package,
                        "version": p.version,
                        "status": status,
                        "description": _doc_line(obj) if obj is not None else "",
                    }
                )
        if what == "agents":
            rows += _alias_rows()
        _emit(rows, ("name", "package", "version", "status", "description"), args.format)
        return 0

    loaded, failed = registry.suites.load_all()
    for exc in failed.values():
        _warn(str(exc))
    if args.suite is not None:
        registry.suites.entry(args.suite)  # unknown -> error with the valid names
        if args.suite in failed:
            raise failed[args.suite]
        loaded = {args.suite: loaded[args.suite]}

    if what == "suites":
        rows = []
        for name in registry.suites.names():
            if args.suite is not None and name != args.suite:
                continue
            p = registry.suites.entry(name).provider
            suite = loaded.get(name)
            rows.append(
                {
                    "name": name,
                    "tasks": len(suite.tasks) if suite else "",
                    "package": p.package,
                    "version": p.version,
                    "status": _suite_status(suite, args.check) if suite else f"error: {failed[name]}",
                    "description": suite.description if suite else "",
                }
            )
            for qualified, p, other, status in _qualified_rows(registry.suites, name):
                rows.append(
                    {
                        "name": qualified,
                        "tasks": len(other.tasks) if other is not None else "",
                        "package": p.package,
                        "version": p.version,
                        "status": _suite_status(other, args.check) if other is not None else status,
                        "description": other.description if other is not None else "",
                    }
                )
        _emit(rows, ("name", "tasks", "package", "version", "status", "description"), args.format)
        return 0

    # tasks
    specs, owners = registry.task_index()
    rows = []
    for tid, spec in specs.items():
        suites = [s for s in owners[tid] if s in loaded]
        if not suites:
            continue
        p = registry.suites.entry(suites[0]).provider
        rows.append(
            {
                "id": tid,
                "suites": ",".join(suites),
                "upstream": spec.upstream_id,
                "horizon": spec.horizon,
                "metric": spec.metric,
                "success": spec.success_key or "",
                "tags": ",".join(sorted(spec.tags)),
                "package": p.package,
                "version": p.version,
                "status": _import_status(spec.requires, args.check, spec.install),
            }
        )
    _emit(rows, ("id", "suites", "upstream", "horizon", "metric", "tags", "package", "status"), args.format)
    return 0


def _qualified_rows(reg: Any, name: str) -> list[tuple[str, Any, Any, str]]:
    """For a name several packages register: each provider by its qualified name `PACKAGE/NAME`, with what
    it loads to (None if it fails) and its status, so `list` shows how to reach every one of them."""
    entry = reg.entry(name)
    if len(entry.providers) < 2:
        return []
    out = []
    for p in entry.providers:
        qualified = entry.qualified(p)
        try:
            out.append((qualified, p, reg.get(qualified), "ok"))
        except ViacError as exc:
            out.append((qualified, p, None, f"error: {exc}"))
    return out


def _suite_status(suite: Any, check: bool) -> str:
    statuses = {_import_status(t.requires, check, t.install) for t in suite.tasks}
    bad = sorted(s for s in statuses if s != "ok")
    return bad[0] if bad else "ok"


# --- agent ----------------------------------------------------------------------------------------


def _cmd_agent(args: argparse.Namespace) -> int:

    resolved = agentspec.parse(args.spec).resolved()
    alias = agentspec.alias_of(args.spec)
    if args.format == "json":
        if alias is not None:  # not part of `resolved()`, which run keys hash
            name, a = alias
            resolved["alias"] = {"name": name, "means": resolved["spec"], "description": a.description}
            resolved["alias"]["paper_code"] = a.paper_code
        print(json.dumps(resolved, indent=2))
        return 0
    if alias is not None:  # in its canonical form, as `list agents` and every table name it
        print(f"alias      {alias[0]} = {resolved['spec']}: {alias[1].description}")
    print(f"spec       {resolved['spec']}")
    print(f"algorithm  {resolved['algorithm']}")
    print(f"operator   {resolved['operator']}")
    rows = [
        {"option": f"{resolved[part]}.{k}", "value": json.dumps(v)}
        for part in ("algorithm", "operator")
        for k, v in resolved[f"{part}_config"].items()
    ]
    print()
    print(render_table(rows, ("option", "value")))
    return 0


def configure_agent(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "agent",
        help="resolve an agent spec: its canonical name and every hyperparameter",
        description="Parse an agent spec such as 'td3', 'vi-td3', 'td3+bon:n=16' or 'sac:lr=1e-3+pg:k=2' and "
        "print its canonical string (the agent's name in every table) and all resolved hyperparameters.",
    )
    p.add_argument(
        "spec",
        help="ALGORITHM[:KEY=VALUE,...][+OPERATOR[:KEY=VALUE,...]], or an alias such as vi-td7 or vi-td3-bon",
    )
    p.add_argument("--format", choices=("table", "json"), default="table")
    p.set_defaults(func=_cmd_agent)


# --- parser ---------------------------------------------------------------------------------------


def configure_list(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "list",
        help="list registered suites, tasks, agents or operators",
        description="List what is registered, from which package and version, and whether it can run here.",
    )
    p.add_argument("what", choices=("suites", "tasks", "agents", "operators"))
    p.add_argument("--suite", help="only this suite (for suites and tasks)")
    p.add_argument("--format", choices=("table", "json"), default="table")
    p.add_argument(
        "--check",
        action="store_true",
        help="import each dependency for real (slower; finds installed-but-broken packages)",
    )
    p.set_defaults(func=_cmd_list)


# Each command lives in its own module with a `configure(subparsers)` that adds its parser and sets
# `func` (the command: namespace -> exit status). Modules import their heavy dependencies inside `func`.
CONFIGURES: tuple[Callable[[argparse._SubParsersAction], None], ...] = (
    configure_list,
    configure_agent,
    cli_run.configure,
    cli_results.configure,
    cli_leaderboard.configure,
)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="viac-bench",
        description="Benchmark value-improved actor-critic agents: list what is registered, run, compare.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=_version_text())
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for configure in CONFIGURES:
        configure(sub)
    return parser


def _show_warning(message: Any, category: type[Warning], *args: Any, **kwargs: Any) -> None:
    """viac-bench's own warnings (a refused plugin entry) as one `viac-bench: warning:` line."""
    if issubclass(category, registry.PluginClashWarning):
        _warn(str(message))
    else:
        _show_other_warning(message, category, *args, **kwargs)


_show_other_warning = warnings.showwarning


#: Control characters (C0, DEL, C1) and the Unicode line and paragraph separators, as Python writes them in
#: a string (a carriage return as backslash-r): an error quotes values it was given (a flag, a stored row),
#: and one holding a line break must not break the error's one line.
_ESCAPED = {c: repr(chr(c))[1:-1] for c in (*range(32), *range(127, 160), 0x2028, 0x2029)}


def main(argv: Sequence[str] | None = None) -> int:
    warnings.showwarning = _show_warning
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    try:
        try:
            return int(args.func(args))
        except (OSError, RuntimeError, MemoryError) as exc:
            if isinstance(exc, BrokenPipeError) or machine_limit(exc) is None:
                raise
            raise machine_limit_error(exc, f"running `viac-bench {args.command}`") from exc
    except FaultError as exc:  # the machine's or a file's fault: one line, exit 1 (130: aborted)
        sys.stderr.write(f"viac-bench: error: {str(exc).translate(_ESCAPED)}\n")
        return exc.exit_status
    except ViacError as exc:  # UsageError and registry errors alike: one line, exit 2
        sys.stderr.write(f"viac-bench: error: {str(exc).translate(_ESCAPED)}\n")
        return 2
    except KeyboardInterrupt:  # Ctrl-C before a run installed its own handling (planning, a read command)
        sys.stderr.write("viac-bench: interrupted (Ctrl-C); nothing stored was lost\n")
        return 130
    except BrokenPipeError:  # `viac-bench list tasks | head`
        return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
