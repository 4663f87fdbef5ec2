"""Lazy registries over Python entry points: tasks (suites), agents and operators.

Nothing is imported when this module is: a registry reads entry-point *metadata* on its first lookup and
imports a plugin's module only when one of its names is loaded. Rules:

- a name registered by two packages is an error naming both (raised when that name is looked up, and listed
  by `viac-bench list`); the same entry point seen twice (one distribution on two sys.path entries) is not;
- an unknown name lists the valid names and the close matches;
- a plugin whose import fails is reported with its package, version and exception, and only its own names
  become unusable.

The framework never imports a plugin by name: built-ins (viac-bench-tasks, viac-bench-agents) are reached
through their entry points exactly like a third party's.
"""

from __future__ import annotations

import importlib.metadata as md
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

from viac_bench import errors
from viac_bench.errors import DuplicateNameError, PluginLoadError, UnknownNameError, UsageError

T = TypeVar("T")

GROUPS = {"tasks": "viac_bench.tasks", "agents": "viac_bench.agents", "operators": "viac_bench.operators"}


@dataclass(frozen=True)
class Provider:
    """Where a registered name comes from."""

    package: str
    version: str
    value: str
    """`module:attr` of an entry point, or `<runtime>` for an object registered in process."""


@dataclass
class Entry(Generic[T]):
    name: str
    providers: list[Provider]
    loader: Callable[[], Any] | None = None
    obj: T | None = None
    error: Exception | None = field(default=None, repr=False)

    @property
    def provider(self) -> Provider:
        return self.providers[0]


class Registry(Generic[T]):
    """One entry-point group. `check(name, obj)` validates (and may unwrap) what a plugin provides."""

    def __init__(self, group: str, kind: str, check: Callable[[str, Any], T]) -> None:
        self.group, self.kind, self._check = group, kind, check
        self._entries: dict[str, Entry[T]] | None = None

    # --- discovery -------------------------------------------------------------------------------
    def _scan(self) -> dict[str, Entry[T]]:
        if self._entries is None:
            entries: dict[str, Entry[T]] = {}
            for ep in md.entry_points(group=self.group):
                dist = getattr(ep, "dist", None)
                prov = Provider(dist.name if dist else "?", dist.version if dist else "?", ep.value)
                self._add(entries, ep.name, prov, ep.load)
            self._entries = entries
        return self._entries

    @staticmethod
    def _add(
        entries: dict[str, Entry[T]], name: str, prov: Provider, loader: Callable[[], Any] | None
    ) -> None:
        if name in entries:
            if prov not in entries[name].providers:
                entries[name].providers.append(prov)
            return
        entries[name] = Entry(name, [prov], loader)

    def register(self, name: str, obj: Any, package: str = "<runtime>", version: str = "") -> None:
        """Register an object in this process (tests, notebooks). A name already taken is an error."""
        entries = self._scan()
        if name in entries:
            other = entries[name].provider
            raise DuplicateNameError(
                f"{self.kind} {name!r} is already registered by {other.package} {other.version} "
                f"({other.value}); cannot register it again from {package}"
            )
        entries[name] = Entry(name, [Provider(package, version, "<runtime>")], None, self._check(name, obj))

    def unregister(self, name: str) -> None:
        """Drop a name registered in this process (the undo of `register`, for tests and notebooks)."""
        self._scan().pop(name, None)

    def reset(self) -> None:
        """Forget everything; the next lookup rescans the installed entry points."""
        self._entries = None

    # --- lookup ----------------------------------------------------------------------------------
    def names(self) -> list[str]:
        return sorted(self._scan())

    def __contains__(self, name: object) -> bool:
        return name in self._scan()

    def __iter__(self) -> Iterator[str]:
        return iter(self.names())

    def entry(self, name: str) -> Entry[T]:
        entries = self._scan()
        if name not in entries:
            raise UnknownNameError(self.kind, name, entries)
        return entries[name]

    def get(self, name: str) -> T:
        entry = self.entry(name)
        if len(entry.providers) > 1:
            both = " and ".join(f"{p.package} {p.version} ({p.value})" for p in entry.providers)
            raise DuplicateNameError(f"{self.kind} {name!r} is registered by two packages: {both}")
        if entry.obj is None and entry.error is None:
            try:
                assert entry.loader is not None
                entry.obj = self._check(name, entry.loader())
            except Exception as exc:  # noqa: BLE001 - any plugin failure is isolated and reported
                # The OS refusing a thread or a process is the machine's limit, never the plugin's failure.
                if errors.machine_limit(exc) is not None:
                    raise errors.machine_limit_error(exc, f"loading {self.kind} {name!r}") from exc
                entry.error = exc
        if entry.error is not None:
            p = entry.provider
            raise PluginLoadError(
                f"{self.kind} {name!r} from {p.package} {p.version} ({p.value}) failed to load: "
                f"{type(entry.error).__name__}: {entry.error}"
            ) from entry.error
        assert entry.obj is not None
        return entry.obj

    def load_all(self) -> tuple[dict[str, T], dict[str, Exception]]:
        """Every name that loads, and the error of every one that does not (for `list`)."""
        ok: dict[str, T] = {}
        failed: dict[str, Exception] = {}
        for name in self.names():
            try:
                ok[name] = self.get(name)
            except (PluginLoadError, DuplicateNameError) as exc:
                failed[name] = exc
        return ok, failed


# --- the three registries ------------------------------------------------------------------------


def _check_suite(name: str, obj: Any) -> Any:
    from viac_bench.api import Suite

    if callable(obj) and not isinstance(obj, Suite):
        obj = obj()
    if not isinstance(obj, Suite):
        raise TypeError(f"entry point must give a viac_bench.api.Suite, got {type(obj).__name__}")
    if obj.name != name:
        raise TypeError(f"entry point {name!r} gives a suite named {obj.name!r}; the two must match")
    return obj


def _check_plugin(kind: str, cls_name: str) -> Callable[[str, Any], Any]:
    """A validator: the entry point gives a `viac_bench.api.<cls_name>` named like the entry point, whose
    config is a frozen dataclass with a default for every field (so a bare name like `td3` is a full spec)."""

    def check(name: str, obj: Any) -> Any:
        import dataclasses

        from viac_bench import api

        cls = getattr(api, cls_name)
        if not isinstance(obj, cls):
            raise TypeError(f"entry point must give a viac_bench.api.{cls_name}, got {type(obj).__name__}")
        if obj.name != name:
            raise TypeError(f"entry point {name!r} gives an {kind} named {obj.name!r}; the two must match")
        cfg = obj.config
        if not (dataclasses.is_dataclass(cfg) and cfg.__dataclass_params__.frozen):  # type: ignore[attr-defined]
            raise TypeError(f"{kind} {name!r}: config must be a frozen dataclass, got {cfg!r}")
        missing = [
            f.name
            for f in dataclasses.fields(cfg)
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        ]
        if missing:
            raise TypeError(f"{kind} {name!r}: config fields without a default: {missing}")
        return obj

    return check


suites: Registry[Any] = Registry(GROUPS["tasks"], "suite", _check_suite)
agents: Registry[Any] = Registry(GROUPS["agents"], "agent", _check_plugin("agent", "AgentPlugin"))
operators: Registry[Any] = Registry(
    GROUPS["operators"], "operator", _check_plugin("operator", "OperatorPlugin")
)


def get_suite(name: str) -> Any:
    """The `viac_bench.api.Suite` registered as `name`."""
    return suites.get(name)


def task_index() -> tuple[dict[str, Any], dict[str, list[str]]]:
    """Every task of every suite that loads, by full id, and the suites each task belongs to.

    A task id given by two different specs (two packages, or one package disagreeing with itself) is an
    error naming both suites: results stored under one id must mean one thing.
    """
    specs: dict[str, Any] = {}
    owners: dict[str, list[str]] = {}
    loaded, _ = suites.load_all()
    for sname, suite in loaded.items():
        for t in suite.tasks:
            if t.id in specs and specs[t.id] != t:
                first = owners[t.id][0]
                raise DuplicateNameError(
                    f"task {t.id!r} is defined differently by suite {first!r} "
                    f"({suites.entry(first).provider.package}) and suite {sname!r} "
                    f"({suites.entry(sname).provider.package})"
                )
            specs.setdefault(t.id, t)
            owners.setdefault(t.id, []).append(sname)
    return specs, owners


def get_task(name: str, suite: str | None = None) -> Any:
    """A task by full id (`dmc/cheetah-run-v1`), or by short name / upstream id, inside `suite` if given.

    Without a suite a short name must be unambiguous across all suites.
    """
    if suite is not None:
        return get_suite(suite).task(name)
    specs, _ = task_index()
    if name in specs:
        return specs[name]
    matches = {t.id: t for t in specs.values() if name in (t.name, f"{t.name}-v{t.version}", t.upstream_id)}
    if len(matches) == 1:
        return next(iter(matches.values()))
    if len(matches) > 1:
        raise UsageError(
            f"task name {name!r} is ambiguous: {', '.join(sorted(matches))}; give a full id or a suite"
        )
    raise UnknownNameError("task", name, specs)
