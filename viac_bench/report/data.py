"""What the leaderboard reads from a store, and the score matrices it builds from it.

A `Board` holds the runs of one suite (by default only the completed ones), each with its evaluation curve,
and answers one question in many forms: "this per-run number, as a ``(runs, tasks)`` matrix per agent", the
array every function of `viac_bench.results.stats` takes. Rows are seeds (the sorted union of the agent's
seeds over
the tasks), columns the board's tasks, NaN a missing run.

`load` reads one suite into a `Board`; `load_suites` reads every suite of a store that has runs that count
(one board each) and says why the others have none (an interrupted campaign, no run completed).
"""

from __future__ import annotations

import functools
import importlib.metadata as md
import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from viac_bench.contracts.errors import UsageError, ViacError
from viac_bench.core import agentspec, registry
from viac_bench.learning.her import VARIANT_SEP, label_suffix
from viac_bench.results import stats
from viac_bench.results.files import status_now, writer_active
from viac_bench.results.store import Attempt, RunRow, Store

Array = stats.Array
Normalize = Literal["reference", "paper"]


# --- agent specs ----------------------------------------------------------------------------------


def split_spec(spec: str) -> tuple[str, list[str]]:
    """``'td3:lr=0.001+bon:n=16'`` -> ``('td3:lr=0.001', ['bon:n=16'])``: the algorithm, its operators
    (`viac_bench.core.agentspec.split`).

    A row label's variant suffix (``/her``: see `label`) stays with the algorithm, so
    ``'td3+expectile/her'`` -> ``('td3/her', ['expectile'])``: its baseline is ``td3/her``, not ``td3``.
    A note after a space (``' (paper code)'``) is for readers only and left out.
    """
    spec = spec.partition(" ")[0]
    spec, bar, variant = spec.partition(VARIANT_SEP)
    head, ops = agentspec.split(spec)
    return head + bar + variant, ops


def plain_agent(spec: str) -> str | None:
    """The default baseline: the same algorithm (with its own parameters) and no operator; None if `spec`
    has no operator (it is a plain agent itself)."""
    head, ops = split_spec(spec)
    return head if ops else None


def label(run: RunRow) -> str:
    """The row label of a run: its agent spec as stored (a store holds today's identities: a run of an
    older definition is moved to them once, `viac_bench.results.store.Store.rekey`), then ``/her`` when it
    used hindsight relabeling with the standard setting (future, k=4) or ``/her:<spec>`` with another
    (``td3+expectile/her:final``), so runs with and without HER are different rows
    (`viac_bench.learning.her.label_suffix`); last ``' (paper code)'`` when the agent is the variant of the
    paper's
    public code that an alias names (`viac_bench.core.agentspec.paper_code_alias`:
    ``td3+bon:resample=true``), or ``' (centralized)'`` for a single-agent algorithm on a multi-agent task:
    the centralized controller, one policy for the whole team, its own row beside the team learners."""

    spec = run.agent
    note = agentspec.PAPER_CODE_NOTE if agentspec.paper_code_alias(spec) else ""
    if _centralized(spec, run.task_id):
        note += CENTRALIZED_NOTE
    return spec + label_suffix(run.config.get("her")) + note


CENTRALIZED_NOTE = " (centralized)"


@functools.lru_cache(maxsize=1024)
def _centralized(spec: str, task_id: str) -> bool:
    """A single-agent algorithm on a multi-agent task (so it ran as the centralized controller); False where
    the task or the algorithm is not installed here."""

    try:
        return registry.get_task(task_id).multiagent and not agentspec.parse(spec).learns_team
    except ViacError:
        return False


# --- tasks ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TaskInfo:
    """What the leaderboard needs of a task: how it is scored and its fixed reference normalizer."""

    id: str
    metric: str  # 'return' or 'success'
    has_success: bool
    reference: stats.Affine | None  # None: the task is not registered here


def task_info(task_id: str, suite: str) -> TaskInfo:

    try:
        spec = registry.get_task(task_id, suite)
    except ViacError:
        try:
            spec = registry.get_task(task_id)
        except ViacError:
            return TaskInfo(task_id, "return", False, None)
    norm = spec.normalizer
    return TaskInfo(spec.id, spec.metric, spec.has_success, stats.Affine(norm.low, norm.high, norm.source))


def spec_key(spec: str) -> str:
    """A spec's canonical string (`agentspec.canonical`: `vi-td3` is `td3+expectile`); the spec as written
    where it does not parse here (its plugin is not installed), so a stored row of such an agent still meets
    the same spelling elsewhere."""
    try:
        return agentspec.canonical(spec)
    except ViacError:
        return spec


def row_key(label: str) -> tuple[str, str]:
    """A row label's (or a spec with a variant's) canonical spec and variant: ``'td3+bon:resample=true/her
    (paper code)'`` -> ``('td3+bon:resample=true', '/her')``: how a spec named elsewhere (an experiment
    file's comparison, a published row's agent) meets the board's rows."""
    spec, bar, variant = label.partition(" ")[0].partition(VARIANT_SEP)
    return spec_key(spec), bar + variant


def suite_task_order(suite: str, names: Sequence[str] | None = None) -> list[str]:
    """The ids of `suite`'s tasks in the suite's order, or of `names` (resolved in the suite) where given:
    the tasks a board or an experiment file plans. Empty where the suite or a named task is not installed
    here (then only a store's own tasks can be named, in sorted order)."""
    try:
        if not names:
            return [t.id for t in registry.get_suite(suite).tasks]
        return [registry.get_task(name, suite).id for name in names]
    except ViacError:
        return []


# --- runs -----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Curve:
    """One run's evaluations, in step order. Arrays have one entry per evaluation; NaN where not recorded."""

    steps: Array
    returns: Array
    success: Array
    q_bias: Array
    updates: Array
    wall_s: Array

    def score(self, metric: str) -> Array:
        return self.success if metric == "success" else self.returns


@dataclass(frozen=True)
class Run:
    row: RunRow
    agent: str
    curve: Curve
    complete: bool = True
    """Marked completed and holding every evaluation of its budget: what counts without `--all-runs` (and
    always in the confirmatory analysis)."""
    attempts: tuple[Attempt, ...] = ()
    """Its attempts' provenance, first to last (`Store.attempts`; a run stored before attempts had rows
    has its last attempt's only)."""

    def provenances(self) -> list[dict[str, Any]]:
        """Every attempt's provenance, or the run's own (its last attempt's) where none is stored."""
        return [a.provenance for a in self.attempts] or [self.row.provenance or {}]

    @property
    def task(self) -> str:
        return self.row.task_id

    @property
    def seed(self) -> int:
        return self.row.seed


def _curve(evals: Sequence[dict[str, Any]]) -> Curve:
    def col(key: str) -> Array:
        return np.array([np.nan if e[key] is None else float(e[key]) for e in evals], dtype=float)

    return Curve(
        steps=col("step"),
        returns=col("return_mean"),
        success=col("success_rate"),
        q_bias=col("q_bias"),
        updates=col("updates"),
        wall_s=col("wall_s"),
    )


@dataclass
class Board:
    """The runs of one suite and the options the tables share."""

    store: Path
    suite: str
    runs: list[Run]
    tasks: list[str]
    agents: list[str]
    info: dict[str, TaskInfo]
    baselines: dict[str, str | None]
    """Each agent's baseline (None: none in the store, or the agent is a baseline itself)."""
    normalize: Normalize
    last_k: int
    all_runs: bool = False
    """Whether runs of every status count (default: only completed runs)."""
    excluded: dict[str, int] = field(default_factory=dict)
    """Runs left out, by status."""
    maps: list[stats.Affine] = field(default_factory=list)
    """One normalizer per task column (reference, or the paper's min-max over the final scores)."""
    alpha: float = stats.ALPHA
    """The significance level of the tables that test (a cell is bold where its adjusted p is below it)."""
    correction: str = stats.CORRECTION
    """How those tables adjust their p-values over their family of tests (`stats.CORRECTIONS`)."""

    # --- matrices ---------------------------------------------------------------------------------
    def seeds(self, agent: str) -> list[int]:
        return sorted({r.seed for r in self.runs if r.agent == agent})

    def matrix(self, agent: str, value: Callable[[Run], float]) -> Array:
        """``value(run)`` of each run of `agent` as a ``(seeds, tasks)`` array, NaN where no run."""
        return self.runs_matrix([r for r in self.runs if r.agent == agent], value)

    def runs_matrix(self, runs: Sequence[Run], value: Callable[[Run], float]) -> Array:
        """``value(run)`` of each of `runs` (at most one per task and seed) as a ``(seeds, tasks)`` array over
        the board's task columns, rows the sorted seeds of `runs`, NaN where no run."""
        seeds = sorted({r.seed for r in runs})
        out = np.full((len(seeds), len(self.tasks)), np.nan)
        row_of, col_of = {s: i for i, s in enumerate(seeds)}, {t: j for j, t in enumerate(self.tasks)}
        for r in runs:
            out[row_of[r.seed], col_of[r.task]] = value(r)
        return out

    def final(self, run: Run, series: Callable[[Curve], Array] | None = None) -> float:
        """The mean of the last `last_k` evaluations of `series` (default: the task's score) of one run."""
        values = series(run.curve) if series else run.curve.score(self.info[run.task].metric)
        tail = values[-self.last_k :]
        tail = tail[np.isfinite(tail)]
        return float(tail.mean()) if tail.size else float("nan")

    def finals(self, agent: str) -> Array:
        return self.matrix(agent, self.final)

    def normalized_finals(self, agent: str) -> Array:
        return stats.normalize(self.finals(agent), self.maps)

    def headline(self, agent: str) -> tuple[stats.MeanSem, int]:
        """Table 1's score of `agent`: per seed, the mean of its normalized finals over the tasks it has
        (`stats.task_averaged`), then mean +- SEM over seeds; and how many tasks it has."""
        m = self.normalized_finals(agent)
        have = [j for j in range(len(self.tasks)) if np.isfinite(m[:, j]).any()]
        return stats.task_averaged(m[:, have]), len(have)

    def rank_agents(self) -> None:
        """Order `agents` by table 1's score, best first (no score last, then by name): every table and plot
        lists agents in this one order."""

        def key(agent: str) -> tuple[float, str]:
            mean = self.headline(agent)[0].mean
            return (-mean if np.isfinite(mean) else np.inf, agent)

        self.agents = sorted(self.agents, key=key)

    def curves(self, agent: str, task: str, metric: str) -> tuple[Array, Array]:
        """The evaluation curves of `agent`'s runs on `task`, on one step axis: ``(steps, scores)``, the
        sorted union of the runs' evaluation steps [S] and each run's `metric` score there [runs, S] (NaN
        where a run has no evaluation at a step). The learning-curve plot and the success table read them."""
        runs = [r for r in self.runs if r.agent == agent and r.task == task]
        steps = np.array(sorted({float(s) for r in runs for s in r.curve.steps}))
        scores = np.full((len(runs), steps.size), np.nan)
        for i, r in enumerate(runs):
            scores[i, np.searchsorted(steps, r.curve.steps)] = r.curve.score(metric)
        return steps, scores

    def missing_tasks(self, agent: str) -> list[str]:
        present = {r.task for r in self.runs if r.agent == agent}
        return [t for t in self.tasks if t not in present]

    def max_seeds(self) -> int:
        return max((len(self.seeds(a)) for a in self.agents), default=0)


def _refuse_collisions(runs: list[Run]) -> None:
    """Two runs in one cell (row label, task, seed) that are different runs (another budget, or a config
    whose canonical name did not change, e.g. an option added with a new default) would silently overwrite
    each other in every table: a one-line error naming them instead."""
    seen: dict[tuple[str, str, int], Run] = {}
    for r in runs:
        cell = (r.agent, r.task, r.seed)
        other = seen.setdefault(cell, r)
        if other is not r:
            a, b = other.row, r.row
            what = [k for k in ("budget", "config") if getattr(a, k) != getattr(b, k)] or ["key"]
            raise UsageError(
                f"runs {a.key} and {b.key} are both {r.agent} on {r.task} seed {r.seed} but differ in "
                f"{' and '.join(what)}; keep such runs in separate stores (--store) or choose with --suite"
            )


def check_alpha(alpha: float) -> float:
    """`alpha` if it is a significance level, strictly between 0 and 1 (NaN is not); else a `UsageError`."""
    if not 0.0 < alpha < 1.0:
        raise UsageError(
            f"--alpha {alpha!r} is not a significance level: give a number strictly between 0 and 1"
        )
    return alpha


def _left_out(run: Any, status: str, evaluated: bool, coverage: Any, all_runs: bool) -> str | None:
    """Why a stored run of `status` does not count on the board (None: it counts). By default only completed
    runs count, and only with every evaluation of their budget (a store written before that rule may lack
    some)."""
    incomplete = status == "completed" and not all_runs and not coverage[run.key].complete
    if (status != "completed" and not all_runs) or not evaluated or incomplete:
        why = status if status != "completed" or all_runs else "completed, no evaluations"
        return "completed, missing evaluations" if incomplete and evaluated else why
    return None


def _counts_text(counts: dict[str, int]) -> str:
    return ", ".join(f"{n} {why}" for why, n in sorted(counts.items()))


@dataclass
class Suites:
    """A store's suites as the leaderboard sees them: the boards of those with runs that count (in the
    store's suite order: sorted by name), and why each other suite was left out."""

    boards: list[Board]
    skipped: dict[str, str]
    """Suite -> why it has no board (`no completed runs (4 interrupted, 596 pending)`)."""


def load(
    store_path: str | Path,
    *,
    suite: str | None = None,
    normalize: Normalize = "reference",
    baseline: str | None = None,
    last_k: int = 1,
    all_runs: bool = False,
    alpha: float = stats.ALPHA,
    correction: str = stats.CORRECTION,
) -> Board:
    """Read one suite of a store into a `Board` (`suite` None: the store's one suite with runs that count;
    several are a `UsageError`, `load_suites` reads them all). Every problem a user can cause is a one-line
    `UsageError`."""
    found = load_suites(
        store_path,
        suite=suite,
        normalize=normalize,
        baseline=baseline,
        last_k=last_k,
        all_runs=all_runs,
        alpha=alpha,
        correction=correction,
    )
    if len(found.boards) > 1:
        names = ", ".join(b.suite for b in found.boards)
        raise UsageError(f"the store holds several suites ({names}); choose one with --suite")
    return found.boards[0]


def load_suites(
    store_path: str | Path,
    *,
    suite: str | None = None,
    normalize: Normalize = "reference",
    baseline: str | None = None,
    last_k: int = 1,
    all_runs: bool = False,
    alpha: float = stats.ALPHA,
    correction: str = stats.CORRECTION,
) -> Suites:
    """Read a store into one `Board` per suite with runs that count (only `suite` where given), reading the
    store once. A suite whose runs all stay out (an interrupted campaign: no run completed) has no board and
    is named in `Suites.skipped` with why; `suite` naming such a suite, or a store where no suite has runs
    that count, is a one-line `UsageError` naming the suites that have."""
    if last_k < 1:
        raise UsageError(f"--last-k must be >= 1, got {last_k}")
    check_alpha(alpha)
    if correction not in stats.CORRECTIONS:
        raise UsageError(f"--correction {correction!r} is unknown; valid: {', '.join(stats.CORRECTIONS)}")
    path = Path(store_path)
    with Store(path, read_only=True) as store:
        rows = store.runs()
        evals = store.evaluations()
        coverage = store.coverage()
        attempts = store.attempts()
    driver = writer_active(path)  # after the connection closed (see `writer_active`)
    if not rows:
        raise UsageError(f"the store {str(path)!r} holds no runs; `viac-bench run` fills it")
    suites = sorted({r.suite for r in rows})
    if suite is not None and suite not in suites:
        raise UsageError(f"the store has no runs of suite {suite!r}; it holds: {', '.join(suites)}")
    by_run: dict[str, list[dict[str, Any]]] = {}
    for e in evals:
        by_run.setdefault(e["run_key"], []).append(e)
    counted: dict[str, list[Run]] = {s: [] for s in suites}
    excluded: dict[str, dict[str, int]] = {s: {} for s in suites}
    for r in rows:
        # as `viac-bench status` counts it (`status_now`)
        why = _left_out(r, status_now(r, driver), r.key in by_run, coverage, all_runs)
        if why is not None:
            excluded[r.suite][why] = excluded[r.suite].get(why, 0) + 1
            continue
        complete = r.status == "completed" and r.key in coverage and coverage[r.key].complete
        curve = _curve(sorted(by_run[r.key], key=lambda e: e["step"]))
        counted[r.suite].append(Run(r, label(r), curve, complete, tuple(attempts.get(r.key, ()))))
    what = "runs with evaluations" if all_runs else "completed runs with evaluations"
    ranked = [s for s in suites if counted[s]]
    skipped = {s: f"no {what} ({_counts_text(excluded[s])})" for s in suites if not counted[s]}
    if suite is not None and suite in skipped:
        have = f"suites that have: {', '.join(ranked)}" if ranked else "no suite of the store has any"
        raise UsageError(
            f"the store {str(path)!r} has no {what} for suite {suite!r} ({_counts_text(excluded[suite])}); "
            + have
        )
    if not ranked:
        if len(suites) == 1:
            counts = _counts_text(excluded[suites[0]])
            raise UsageError(f"the store {str(path)!r} has no {what} for suite {suites[0]!r} ({counts})")
        each = "; ".join(f"{s}: {_counts_text(excluded[s])}" for s in suites)
        raise UsageError(f"the store {str(path)!r} has no {what} in any of its suites ({each})")
    names = [suite] if suite is not None else ranked

    def board(name: str) -> Board:
        return _board(
            path,
            name,
            counted[name],
            excluded[name],
            baseline,
            normalize=normalize,
            last_k=last_k,
            all_runs=all_runs,
            alpha=alpha,
            correction=correction,
        )

    boards = [board(s) for s in names]
    return Suites(boards, {} if suite is not None else skipped)


def _board(
    path: Path,
    suite: str,
    runs: list[Run],
    excluded: dict[str, int],
    baseline: str | None,
    *,
    normalize: Normalize,
    last_k: int,
    all_runs: bool,
    alpha: float,
    correction: str,
) -> Board:
    """The `Board` of one suite's runs that count."""
    _refuse_collisions(runs)

    order = suite_task_order(suite)
    present = {r.task for r in runs}
    tasks = [t for t in order if t in present] + sorted(present - set(order))
    info = {t: task_info(t, suite) for t in tasks}
    agents = sorted({r.agent for r in runs}, key=lambda a: (split_spec(a)[0], a != split_spec(a)[0], a))

    if baseline is not None and baseline not in agents:  # a spec given without its label's note
        baseline = next((a for a in agents if split_spec(a) == split_spec(baseline)), baseline)
    if baseline is not None and baseline not in agents:
        raise UsageError(f"baseline {baseline!r} has no runs in suite {suite!r}; agents: {', '.join(agents)}")

    def baseline_of(agent: str) -> str | None:
        base = baseline if baseline is not None else plain_agent(agent)
        return base if base != agent and base in agents else None

    board = Board(
        store=path,
        suite=suite,
        runs=runs,
        tasks=tasks,
        agents=agents,
        info=info,
        baselines={a: baseline_of(a) for a in agents},
        normalize=normalize,
        last_k=last_k,
        all_runs=all_runs,
        excluded=excluded,
        alpha=alpha,
        correction=correction,
    )
    if normalize == "paper":
        board.maps = stats.minmax_normalizers({a: board.finals(a) for a in agents})
    else:
        unknown = [t for t in tasks if info[t].reference is None]
        if unknown:
            raise UsageError(
                f"task(s) {', '.join(unknown)} are not registered here, so their reference normalizer is "
                "unknown: install their plugin or use --normalize paper"
            )
        board.maps = [info[t].reference for t in tasks]  # type: ignore[misc]
    board.rank_agents()
    return board


# --- provenance -----------------------------------------------------------------------------------


def _num(x: float) -> float | None:
    """A normalizer's bound for an export: JSON has no NaN (a min-max over no finite score has none)."""
    return float(x) if np.isfinite(x) else None


def host_of(prov: dict[str, Any]) -> str | None:
    """How exports name the machine an attempt ran on: its host id (CPU model and machine hash) where
    recorded, else the host name and CPU model (older runs); None where nothing was recorded."""
    if prov.get("host_id"):
        return str(prov["host_id"])
    if prov.get("host") or prov.get("cpu"):
        return f"{prov.get('host', '?')} ({prov.get('cpu', '?')})"
    return None


def _diff_note(prov: dict[str, Any]) -> str:
    """A dirty commit's diff, named by the start of its hash (the diff itself is in the store's attempts)."""
    sha = prov.get("git_dirty_diff_sha256")
    return f" (diff {str(sha)[:12]})" if sha else ""


def metadata(board: Board) -> dict[str, Any]:
    """What every export names: its store, budgets, seeds, package versions, hosts, and the options."""
    versions: dict[str, set[str]] = {}
    hosts: set[str] = set()
    commits: set[str] = set()
    for r in board.runs:
        for prov in r.provenances():
            for name, v in (prov.get("packages") or {}).items():
                versions.setdefault(name, set()).add(str(v))
            host = host_of(prov)
            if host is not None:
                hosts.add(host)
            if prov.get("git_commit") is not None:
                commits.add(str(prov["git_commit"]) + _diff_note(prov))
    budgets = sorted({json.dumps(r.row.budget, sort_keys=True) for r in board.runs})
    attempts = [a for r in board.runs for a in r.attempts]
    migrated = sum(a.provenance.get("recorded") == "migrated" for a in attempts)
    return {
        "store": str(board.store),
        "suite": board.suite,
        "runs": len(board.runs),
        "runs_counted": "runs of every status that have evaluations"
        if board.all_runs
        else "completed runs only",
        "excluded_runs": dict(sorted(board.excluded.items())),
        "tasks": list(board.tasks),
        "agents": list(board.agents),
        "seeds": sorted({r.seed for r in board.runs}),
        "budgets": [json.loads(b) for b in budgets],
        "packages": {k: ", ".join(sorted(v)) for k, v in sorted(versions.items())},
        "git_commits": sorted(commits),
        "hosts": sorted(hosts),
        "attempts": f"{len(attempts)} attempts recorded over {len(board.runs)} runs"
        + (
            f" ({migrated} by a store migration: the last attempt of a run stored before each attempt was "
            "recorded, earlier ones unknown)"
            if migrated
            else ""
        ),
        "normalize": board.normalize,
        # each task's normalizer as the normalized scores of the export used it: (score - low) / (high - low)
        "normalizers": {
            t: {"low": _num(m.low), "high": _num(m.high), "source": m.source}
            for t, m in zip(board.tasks, board.maps, strict=True)
        },
        "last_k": board.last_k,
        "baselines": {a: b for a, b in board.baselines.items()},
        "significance": f"alpha {board.alpha}, p-values {_CORRECTION_NAMES[board.correction]}",
        "statistics": (
            f"scipy {_version('scipy')}: intervals by statistic "
            + ", ".join(f"{k} {m}" for k, m in stats.DEFAULT_INTERVALS.items())
            + f" (stratified bootstrap, {stats.BOOTSTRAP_RESAMPLES} resamples; coverage-checked), "
            "scipy.stats.ttest_ind(equal_var=False)"
        ),
    }


#: How the provenance and the captions name each of `stats.CORRECTIONS`.
_CORRECTION_NAMES = {
    "holm": "adjusted by Holm-Bonferroni over each table's tests",
    "bh": "adjusted by Benjamini-Hochberg over each table's tests",
    "none": "not adjusted (uncorrected)",
}


def _version(dist: str) -> str:

    try:
        return md.version(dist)
    except md.PackageNotFoundError:
        return "?"
