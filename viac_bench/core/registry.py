"""Lazy registries over Python entry points: tasks (suites), agents and operators.

Nothing is imported when this module is: a registry reads entry-point *metadata* on its first lookup and
imports a plugin's module only when one of its names is loaded. Rules:

- a name registered by two packages: if one of them is viac-bench's own (`BUILTIN_PACKAGES`), the built-in
  keeps the name, and the other package's entry is refused with one warning (`PluginClashWarning`) naming
  both; otherwise the name is an error naming both (raised when it is looked up, and listed by
  `viac-bench list`). Either way every provider stays reachable by its qualified name `PACKAGE/NAME`
  (`acme-plugin/td3`), which is also the name its results are stored under. The same entry point seen
  twice (one distribution on two sys.path entries) is no clash;
- an unknown name lists the valid names and the close matches;
- a plugin whose import fails is reported with its package, version and exception, and only its own names
  become unusable.

The framework never imports a plugin by name: built-ins (viac-bench-tasks, viac-bench-agents) are reached
through their entry points exactly like a third party's; `BUILTIN_PACKAGES` only decides who keeps a name.
"""

from __future__ import annotations

import dataclasses
import importlib.metadata as md
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

from viac_bench import contracts
from viac_bench.contracts import Suite, errors
from viac_bench.contracts.errors import DuplicateNameError, PluginLoadError, UnknownNameError, UsageError
from viac_bench.learning import her

T = TypeVar("T")

GROUPS = {"tasks": "viac_bench.tasks", "agents": "viac_bench.agents", "operators": "viac_bench.operators"}

#: viac-bench's own distributions: a name one of them registers stays theirs when a third party's package
#: registers it too (the other entry is refused, with a warning, and reachable as `PACKAGE/NAME`).
BUILTIN_PACKAGES = frozenset({"viac-bench", "viac-bench-tasks", "viac-bench-agents"})

#: Separates a package from a registered name in a qualified name: `acme-plugin/td3`.
QUALIFIER = "/"


class PluginClashWarning(UserWarning):
    """A third party's entry point was refused because a built-in already registers its name."""


def _canonical_package(name: str) -> str:
    """A distribution name as pip compares them (PEP 503: case, `_` and `.` do not matter)."""
    return "-".join(name.replace("_", "-").replace(".", "-").lower().split("-"))


@dataclass(frozen=True)
class Provider:
    """Where a registered name comes from."""

    package: str
    version: str
    value: str
    """`module:attr` of an entry point, or `<runtime>` for an object registered in process."""

    @property
    def builtin(self) -> bool:
        return _canonical_package(self.package) in BUILTIN_PACKAGES


@dataclass
class _Source(Generic[T]):
    """One provider of a name and what loading it gave."""

    provider: Provider
    loader: Callable[[], Any] | None = None
    obj: T | None = None
    error: Exception | None = field(default=None, repr=False)


@dataclass
class Entry(Generic[T]):
    """A registered name and every package that provides it (the one that keeps the name first)."""

    name: str
    sources: list[_Source[T]]
    refused: list[Provider] = field(default_factory=list)
    """Third-party providers set aside because a built-in keeps the name (reachable as `PACKAGE/NAME`)."""

    @property
    def providers(self) -> list[Provider]:
        return [s.provider for s in self.sources]

    @property
    def provider(self) -> Provider:
        return self.sources[0].provider

    @property
    def contenders(self) -> list[Provider]:
        """The providers that claim the bare name (all of them, unless a built-in keeps it)."""
        return [p for p in self.providers if p not in self.refused]

    def qualified(self, provider: Provider) -> str:
        return f"{provider.package}{QUALIFIER}{self.name}"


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
            for entry in entries.values():
                self._settle(entry)
            self._entries = entries
        return self._entries

    @staticmethod
    def _add(
        entries: dict[str, Entry[T]], name: str, prov: Provider, loader: Callable[[], Any] | None
    ) -> None:
        if name not in entries:
            entries[name] = Entry(name, [])
        if prov not in entries[name].providers:
            entries[name].sources.append(_Source(prov, loader))

    def _settle(self, entry: Entry[T]) -> None:
        """Who keeps a name that several packages register: a single built-in does, with a warning about each
        refused third party; otherwise nobody (looking the bare name up is an error naming them all)."""
        builtin = [s for s in entry.sources if s.provider.builtin]
        if len(entry.sources) < 2 or len(builtin) != 1:
            return
        entry.sources.sort(key=lambda s: not s.provider.builtin)  # the built-in first
        keeper = entry.provider
        for other in entry.providers[1:]:
            entry.refused.append(other)
            warnings.warn(
                f"{self.kind} {entry.name!r} of {other.package} {other.version} ({other.value}) is refused: "
                f"{keeper.package} {keeper.version} registers {entry.name!r} and keeps it; to use "
                f"{other.package}'s, name it {entry.qualified(other)!r}",
                PluginClashWarning,
                stacklevel=4,
            )

    def register(self, name: str, obj: Any, package: str = "<runtime>", version: str = "") -> None:
        """Register an object in this process (tests, notebooks). A name already taken is an error."""
        entries = self._scan()
        if name in entries:
            other = entries[name].provider
            raise DuplicateNameError(
                f"{self.kind} {name!r} is already registered by {other.package} {other.version} "
                f"({other.value}); cannot register it again from {package}"
            )
        source: _Source[T] = _Source(Provider(package, version, "<runtime>"), None, self._check(name, obj))
        entries[name] = Entry(name, [source])

    def unregister(self, name: str) -> None:
        """Drop a name registered in this process (the undo of `register`, for tests and notebooks)."""
        self._scan().pop(name, None)

    def reset(self) -> None:
        """Forget everything; the next lookup rescans the installed entry points."""
        self._entries = None

    # --- lookup ----------------------------------------------------------------------------------
    def names(self) -> list[str]:
        """The registered (bare) names."""
        return sorted(self._scan())

    def qualified_names(self) -> list[str]:
        """`PACKAGE/NAME` of every provider of every name."""
        return sorted(e.qualified(p) for e in self._scan().values() for p in e.providers)

    def __contains__(self, name: object) -> bool:
        if not isinstance(name, str):
            return False
        try:
            self._find(name)
        except UnknownNameError:
            return False
        return True

    def __iter__(self) -> Iterator[str]:
        return iter(self.names())

    def entry(self, name: str) -> Entry[T]:
        """The entry of a bare or qualified name."""
        return self._find(name)[0]

    def _find(self, name: str) -> tuple[Entry[T], _Source[T] | None]:
        """The entry of `name` and, for a qualified name, the source it selects."""
        entries = self._scan()
        package, sep, bare = name.rpartition(QUALIFIER)
        if not sep:
            if name not in entries:
                raise UnknownNameError(self.kind, name, entries)
            return entries[name], None
        entry = entries.get(bare)
        for source in entry.sources if entry is not None else []:
            if _canonical_package(source.provider.package) == _canonical_package(package):
                return entry, source  # type: ignore[return-value]
        raise UnknownNameError(self.kind, name, [*entries, *self.qualified_names()])

    def get(self, name: str) -> T:
        """The object registered as `name`, or as `PACKAGE/NAME` by that package."""
        entry, source = self._find(name)
        if source is None:
            contenders = sorted(entry.contenders, key=lambda p: _canonical_package(p.package))
            if len(contenders) > 1:
                both = " and ".join(f"{p.package} {p.version} ({p.value})" for p in contenders)
                choose = ", ".join(repr(entry.qualified(p)) for p in contenders)
                raise DuplicateNameError(
                    f"{self.kind} {name!r} is registered by two packages: {both}; name one: {choose}"
                )
            source = entry.sources[0]
        if source.obj is None and source.error is None:
            try:
                assert source.loader is not None
                source.obj = self._check(entry.name, source.loader())
            except Exception as exc:  # noqa: BLE001 - any plugin failure is isolated and reported
                # The OS refusing a thread or a process is the machine's limit, never the plugin's failure.
                if errors.machine_limit(exc) is not None:
                    raise errors.machine_limit_error(exc, f"loading {self.kind} {name!r}") from exc
                source.error = exc
        if source.error is not None:
            p = source.provider
            raise PluginLoadError(
                f"{self.kind} {name!r} from {p.package} {p.version} ({p.value}) failed to load: "
                f"{type(source.error).__name__}: {source.error}"
            ) from source.error
        assert source.obj is not None
        return source.obj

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
    if callable(obj) and not isinstance(obj, Suite):
        obj = obj()
    if not isinstance(obj, Suite):
        raise TypeError(f"entry point must give a viac_bench.contracts.Suite, got {type(obj).__name__}")
    if obj.name != name:
        raise TypeError(f"entry point {name!r} gives a suite named {obj.name!r}; the two must match")
    for task in obj.tasks:
        her.parse(task.her)  # a bad HER default is the plugin's error, raised when its suite loads
    return obj


def _check_plugin(kind: str, cls_name: str) -> Callable[[str, Any], Any]:
    """A validator: the entry point gives a `viac_bench.contracts.<cls_name>` named like the entry point,
    whose
    config is a frozen dataclass with a default for every field (so a bare name like `td3` is a full spec)."""

    def check(name: str, obj: Any) -> Any:
        cls = getattr(contracts, cls_name)
        if not isinstance(obj, cls):
            raise TypeError(
                f"entry point must give a viac_bench.contracts.{cls_name}, got {type(obj).__name__}"
            )
        if obj.name != name:
            raise TypeError(f"entry point {name!r} gives an {kind} named {obj.name!r}; the two must match")
        cfg = obj.config
        frozen = dataclasses.is_dataclass(cfg) and getattr(cfg, "__dataclass_params__").frozen  # noqa: B009
        if not frozen:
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
    """The `viac_bench.contracts.Suite` registered as `name` (or as `PACKAGE/NAME`: a provider that does not
    keep
    the bare name). A suite chosen by its qualified name must not redefine a task id of the suites that do
    keep their names: results stored under one id must mean one thing."""
    suite = suites.get(name)
    if QUALIFIER in name:
        specs, owners = task_index()
        for t in suite.tasks:
            if t.id in specs and specs[t.id] != t:
                raise DuplicateNameError(
                    f"task {t.id!r} is defined differently by suite {name!r} and suite {owners[t.id][0]!r} "
                    f"({suites.entry(owners[t.id][0]).provider.package})"
                )
    return suite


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
