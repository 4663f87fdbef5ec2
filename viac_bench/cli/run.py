"""`viac-bench run`: a suite x agents x seeds, stored, resumable, on local workers (or another executor).

The flags (over an experiment file's keys: `--config`) make one `RunRequest`, from which
`viac_bench.run.plan.build_plan` builds the plan. Every field is validated before any run starts or anything
stored changes; a bad one is one line, exit 2.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import importlib
import math
import os
import sys
import time
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from viac_bench.api import PRESETS
from viac_bench.errors import UsageError
from viac_bench.results.store import DEFAULT_STORE, Store
from viac_bench.run import allocator, checkpoint_folder, devices, experiment, tracking
from viac_bench.run.driver import drive
from viac_bench.run.executors import EXECUTORS
from viac_bench.run.plan import (
    MAX_INT,
    Job,
    Plan,
    RunOptions,
    build_plan,
    check_learning_starts,
    group_seeds,
    members,
    seed_bucket,
)
from viac_bench.run.progress import (
    LONG_PLAN_S,
    SHORT_PRESETS,
    Alternative,
    long_plan_levers,
    make_reporter,
    probe_estimate,
)
from viac_bench.run.request import RunRequest
from viac_bench.run.tracking import TRACKERS

#: `--torch-threads` at most this many times the cores (more only oversubscribes, and far more crashes).
THREADS_PER_CORE = 4


def _positive(name: str, value: int | None) -> None:
    if value is not None and value <= 0:
        raise UsageError(f"{name} must be > 0, got {value}")
    if value is not None and value > MAX_INT:
        raise UsageError(f"{name} must be at most 2^63 - 1 (SQLite's integers), got {value}")


def check_limits(request: RunRequest) -> None:
    """The fields of the request that the plan does not read, in range (one line each, exit 2)."""
    _positive("--checkpoint-every", request.checkpoint_every)
    _positive("--track-every", request.track_every)
    if request.env_workers is not None and request.env_workers < 0:
        raise UsageError(f"--env-workers must be >= 0, got {request.env_workers}")
    if not (math.isfinite(request.log_every) and request.log_every > 0):
        raise UsageError(f"--log-every must be a number of seconds > 0, got {request.log_every}")
    if request.torch_threads is not None:
        cores = os.cpu_count() or 1
        if request.executor == "ray" and request.cpus_per_run is not None:  # a run's node may have more cores
            cores = max(cores, math.ceil(request.cpus_per_run))
        most = THREADS_PER_CORE * cores
        if not 1 <= request.torch_threads <= most:
            raise UsageError(
                f"--torch-threads must be between 1 and {most} ({THREADS_PER_CORE} x {cores} cores), got "
                f"{request.torch_threads}"
            )
    allocator.check()


def resolve_args(args: argparse.Namespace) -> tuple[RunRequest, dict[str, Any]]:
    """The request `run`'s flags make: each field the command line's, else the --config file's, else
    `RunRequest`'s default. Also returns the values the file gave (by destination, as the file spells them),
    for error messages."""
    values: dict[str, Any] = {}
    raw: dict[str, Any] = {}
    if args.config is not None:
        values, raw = experiment.read(args.config, add_arguments)
    request, from_file = RunRequest.layered(vars(args), values)
    return request, {dest: raw[dest] for dest in from_file}


def make_plan(args: argparse.Namespace) -> Plan:
    """The plan `run`'s flags (and their --config file) ask for, every campaign field checked."""
    return build_plan(resolve_args(args)[0])


def _levers(plan: Plan, batched: bool, executor: str) -> str:
    """What would shorten this plan (`long_plan_levers`): the suite's presets shorter than the one it runs
    (none where --steps sets the budget), batching and Ray where not already in use."""
    shorter = [] if any(plan.sets("steps", task) for task in plan.tasks) else _shorter_presets(plan)
    return long_plan_levers(shorter, batched, executor)


def _alternatives(
    plan: Plan, done: set[str], vectorize: int, checkpoint_dir: Path, executor: str
) -> tuple[list[list[Alternative]], str]:
    """The plans one lever away from `plan`, by family, for a long plan's advice (`ranked_levers`): each
    shorter preset (unless --steps sets the budget), each agent left out, each task left out, and (seeds
    not batched) fewer seeds; and the levers no probe can time (batching, more machines). An alternative
    that would not plan (a preset whose learning start is past its steps) is left out."""

    def jobs(other: Plan) -> list[Job]:
        check_learning_starts(other)
        return group_seeds([s for s in other.grid() if s.key not in done], vectorize, checkpoint_dir)

    def family(options: list[tuple[str, Plan]]) -> list[Alternative]:
        out: list[Alternative] = []
        for text, other in options:
            try:
                out.append((text, jobs(other)))
            except UsageError:
                continue
        return out

    presets = [] if any(plan.sets("steps", t) for t in plan.tasks) else _shorter_presets(plan)
    names = [a.canonical for a in plan.agents]
    families = [  # each shorter preset on its own: a smoke budget is not what a quick one is for
        *(family([(f"--preset {p}", dataclasses.replace(plan, preset=p))]) for p in presets),
        family(
            [
                (
                    f"without {name} (--agents {' '.join(n for n in names if n != name)})",
                    dataclasses.replace(plan, agents=tuple(a for a in plan.agents if a.canonical != name)),
                )
                for name in names
                if len(names) > 1
            ]
        ),
        family(
            [
                (
                    f"without {t.name} (--tasks {' '.join(o.name for o in plan.tasks if o is not t)})",
                    dataclasses.replace(plan, tasks=tuple(o for o in plan.tasks if o is not t)),
                )
                for t in plan.tasks
                if len(plan.tasks) > 1
            ]
        ),
        family(
            [
                (f"--seeds {n}", dataclasses.replace(plan, seeds=plan.seeds[:n]))
                for n in (1, 3, 5)
                if n < len(plan.seeds)
            ]
        ),
    ]
    return families, long_plan_levers([], vectorize > 1, executor, budget=False)


def _shorter_presets(plan: Plan) -> list[str]:
    after = SHORT_PRESETS.index(plan.preset) + 1 if plan.preset in SHORT_PRESETS else 0
    return [p for p in SHORT_PRESETS[after:] if p in plan.suite.presets]


def _executor_class(request: RunRequest) -> Any:
    """The class `--executor` names, with its own flags checked (before anything is stored)."""
    name = request.executor
    if name not in EXECUTORS:
        raise UsageError(f"unknown executor {name!r}; valid: {', '.join(EXECUTORS)}")
    if request.workers is not None and request.workers < 1:
        raise UsageError(f"--workers must be >= 1, got {request.workers}")
    if request.max_retries < 0:
        raise UsageError(f"--max-retries must be >= 0, got {request.max_retries}")
    if name != "ray":
        ray_flags = {"--ray-address": request.ray_address, "--cpus-per-run": request.cpus_per_run}
        ray_flags["--gpus-per-run"] = request.gpus_per_run
        given = [flag for flag, value in ray_flags.items() if value is not None]
        if given:
            raise UsageError(f"{given[0]} needs --executor ray")
    module, cls_name = EXECUTORS[name].split(":")
    cls = getattr(importlib.import_module(module), cls_name)
    check_args = getattr(cls, "check_args", None)
    if check_args is not None:  # the executor reads the request's fields by the flags' names
        check_args(request)
    return cls


def _vectorize_seeds(request: RunRequest, agents: Sequence[Any]) -> int | None:
    """`--vectorize-seeds`, checked before anything is written: None for `auto` (resolved by
    `auto_seed_batch` once the runs to do are known), else an integer >= 1; a number > 1 needs every agent's
    algorithm able to hold a seed axis (with `auto`, the algorithms that cannot just run each seed alone)."""
    raw = str(request.vectorize_seeds).strip().lower()
    if raw == "auto":
        return None
    try:
        size = int(raw)
    except ValueError:
        raise UsageError(
            f"--vectorize-seeds {request.vectorize_seeds!r} is not a number; valid: auto or an integer >= 1"
        ) from None
    if size < 1:
        raise UsageError(f"--vectorize-seeds must be auto or an integer >= 1, got {size}")
    if size > 1:
        unable = {a.algorithm: a.seed_axis_note for a in agents if not a.supports_seed_axis}
        if unable:
            able = sorted({a.algorithm for a in agents if a.supports_seed_axis})
            why = "; ".join(f"{name}: {note}" for name, note in sorted(unable.items()) if note)
            why = why or "their class does not set supports_seed_axis"
            raise UsageError(
                f"--vectorize-seeds {size}: algorithm(s) {', '.join(sorted(unable))} cannot batch seeds "
                f"({why}); able here: {', '.join(able) or 'none'}; use --vectorize-seeds 1 for them"
            )
    return size


def auto_seed_batch(todo: Sequence[Any], workers: int) -> int:
    """`--vectorize-seeds auto`: the group size S that batches the seeds of each (task, agent, config, budget)
    of `todo` while leaving no worker idle. With at least `workers` such buckets, all of a bucket's seeds
    train in one process (S = the largest bucket); with fewer, each bucket splits into enough groups to give
    every worker one. A batched seed computes what it would alone up to float reassociation, and on CPUs a
    group of S small networks costs far less than S processes (benchmarks/results/throughput.md)."""
    buckets = Counter(seed_bucket(s) for s in todo)
    if not buckets:
        return 1
    largest = max(buckets.values())
    splits = math.ceil(workers / len(buckets))
    return max(1, math.ceil(largest / splits))


def _device(request: RunRequest, agents: Sequence[Any]) -> str:
    """--device checked before anything runs: spelled validly; with the local executor also present on this
    machine (`auto` resolved here) and supported by every agent (Ray workers resolve `auto` themselves)."""
    device = devices.check(request.device)
    if request.executor == "local":
        device = devices.resolve(device)
    if device not in ("auto", "cpu"):
        unable = sorted({a.algorithm for a in agents if not a.supports_device})
        if unable:
            raise UsageError(
                f"--device {device}: agent(s) {', '.join(unable)} train on the CPU only; valid for them: cpu"
            )
    return device


def _cmd_run(args: argparse.Namespace) -> int:
    request, origin = resolve_args(args)
    try:
        return _run(request, dry_run=args.dry_run, yes=args.yes)
    except UsageError as exc:  # name the file's key when its value was the bad one
        raise UsageError(experiment.blame(str(exc), origin, args.config)) from None


def _run(request: RunRequest, *, dry_run: bool, yes: bool) -> int:
    plan = build_plan(request)
    check_limits(request)
    executor_class = _executor_class(request)
    trackers = tracking.check(request.track)
    store_path = Path(request.store)
    specs = plan.grid()
    vectorize_flag = _vectorize_seeds(request, plan.agents)
    device = _device(request, plan.agents)
    checkpoint_dir = (
        Path(request.checkpoint_dir) if request.checkpoint_dir else store_path.parent / "checkpoints"
    )
    checkpoint_folder.check(checkpoint_dir, given=request.checkpoint_dir is not None)
    with contextlib.ExitStack() as cleanup:
        if dry_run:  # the plan only: the store is read if it exists, nothing is created or started
            store = cleanup.enter_context(Store(store_path, read_only=True)) if store_path.exists() else None
        else:
            # The store holds the one-writer lock from here on (every path and link to its file meets it),
            # and the checkpoint folder a lock of its own (two stores in one folder share its default).
            store = cleanup.enter_context(Store(store_path))
            cleanup.enter_context(checkpoint_folder.hold(checkpoint_dir, store_path))
        # A run whose stored rows are damaged is set aside, untouched, and the rest of the plan runs.
        damaged = store.damaged([s.key for s in specs]) if store else {}
        for why in damaged.values():
            print(f"set aside: {why}", flush=True)
        specs = [s for s in specs if s.key not in damaged]
        done = store.completed([s.key for s in specs]) if store else set()
        todo = [s for s in specs if request.force or s.key not in done]
        vectorize = vectorize_flag
        if vectorize is None:  # auto; a cluster spreads runs over its CPUs, batching there is asked by number
            workers_hint = request.workers or os.cpu_count() or 1
            vectorize = auto_seed_batch(todo, workers_hint) if request.executor == "local" else 1
        jobs = group_seeds(todo, vectorize, checkpoint_dir)
        if dry_run and request.executor != "local":  # a cluster's size is known once it is joined
            workers, threads = request.workers or 1, request.torch_threads or 1
        else:
            executor = executor_class.from_args(request, len(jobs))
            if hasattr(executor, "close"):  # e.g. the Ray instance a RayExecutor started
                cleanup.callback(executor.close)
            workers, threads = executor.workers, executor.torch_threads
        options = RunOptions(
            checkpoint_dir=checkpoint_dir,
            checkpoint_every=request.checkpoint_every,
            torch_threads=threads,
            keep_checkpoints=request.keep_checkpoints,
            vectorize_seeds=vectorize,
            device=device,
            env_workers=request.env_workers or 0,
            track_every=request.track_every if trackers else None,  # nothing to send without a tracker
        )
        cluster = getattr(executor, "cluster", "")
        if cluster:
            print(cluster, flush=True)
        total_steps = sum(s.budget.steps for s in specs)
        eta, eta_s = None, None
        if jobs and not request.no_probe:
            levers = _levers(plan, vectorize > 1, request.executor)
            eta, eta_s = probe_estimate(
                jobs,
                workers,
                threads,
                levers,
                lambda: _alternatives(plan, done, vectorize, checkpoint_dir, request.executor),
            )
        print(
            f"plan: {len(specs) + len(damaged)} runs ({len(plan.tasks)} tasks x {len(plan.agents)} agents x "
            f"{len(plan.seeds)} seeds, preset {plan.preset}), {total_steps:,} env steps; "
            + (f"{len(damaged)} set aside (damaged rows, above), " if damaged else "")
            + f"{len(done)} already complete{' (rerun: --force)' if request.force and done else ''}, "
            f"{len(todo)} to run"
            + (f" as {len(jobs)} job(s) of up to {vectorize} seeds" if vectorize > 1 else "")
            + f" on {workers} {request.executor} worker(s) x {threads} torch thread(s), device {device}"
            + plan.her_text()
            + (f"; ETA {eta}" if eta else ""),
            flush=True,
        )
        if dry_run:
            print("dry run: nothing was created or started (run it without --dry-run)")
            return 0
        if eta_s is not None and eta_s >= LONG_PLAN_S and not yes and _declined(f"Start this plan ({eta})?"):
            print("not started: nothing was run (--yes starts a long plan without asking)")
            return 1
        groups = [[s.key for s in members(job)] for job in jobs]
        reporter = make_reporter(todo, interval=request.log_every, stream=sys.stdout, groups=groups)
        tracker = tracking.Tracking(trackers, store_path.parent, reporter.message)
        t0 = time.time()
        try:
            summary = drive(
                specs, store, executor, options, force=request.force, reporter=reporter, tracker=tracker
            )
        finally:
            tracker.close()
            reporter.close()
        _print_summary(summary, specs, time.time() - t0)
        if damaged:
            print(f"  set aside {len(damaged)} run(s) whose stored rows are damaged (listed before the plan)")
        if summary.stopped_by is not None:  # a user's interrupt: the shell's convention, 128 + the signal
            return 128 + int(summary.stopped_by)
        return 0 if summary.ok and not damaged else 1


def _declined(question: str) -> bool:
    """Whether a user at a terminal declines `question` (anything but y or yes, end of input included);
    False without asking where stdin or stdout is not a terminal: scripts and pipes go on as before."""
    if not (sys.stdin.isatty() and sys.stdout.isatty()):
        return False
    try:
        answer = input(f"{question} [y/N] ")
    except EOFError:
        return True
    return answer.strip().lower() not in ("y", "yes")


#: Per-run lines of one status the summary prints at most; past it, it names the `status` command that
#: lists them all, so a stopped campaign of hundreds of runs ends in a screenful.
SUMMARY_RUNS = 10


def _print_summary(summary: Any, specs: Sequence[Any], seconds: float) -> None:
    labels = {s.key: s.label for s in specs}
    print(
        f"summary: {len(summary.completed)} completed, {len(summary.failed)} failed, "
        f"{len(summary.interrupted)} interrupted, {len(summary.skipped)} skipped (already complete)"
        + (f", {len(summary.not_started)} not started" if summary.not_started else "")
        + f" in {seconds:.0f} s"
    )
    failed = [f"  failed {k} ({labels[k]}): {error}" for k, error in summary.failed.items()]
    interrupted = [
        f"  interrupted {k} ({labels[k]}): resumes at the next `viac-bench run`" for k in summary.interrupted
    ]
    for status, lines in (("failed", failed), ("interrupted", interrupted)):
        for line in lines[:SUMMARY_RUNS]:
            print(line)
        if len(lines) > SUMMARY_RUNS:
            print(
                f"  ... and {len(lines) - SUMMARY_RUNS} more {status}: "
                f"`viac-bench status --status {status}` lists them"
            )
    if summary.not_started:
        print(
            f"  not started: {len(summary.not_started)} run(s), still pending: the next `viac-bench run` "
            "starts them (`viac-bench status --status pending` lists them)"
        )
    by_node: dict[str, int] = {}
    for node in summary.nodes.values():
        by_node[node] = by_node.get(node, 0) + 1
    if by_node:
        print("ran on: " + "; ".join(f"{node}: {n} run(s)" for node, n in sorted(by_node.items())))


def configure(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "run",
        help="run a suite x agents x seeds into the store (resumes what is unfinished)",
        description=(
            "Run every (task, agent, seed) of a suite, storing every evaluation. Completed runs are skipped "
            "(--force reruns them); unfinished ones resume from their last checkpoint. Every flag can also "
            "be a key of a TOML experiment file (--config FILE); flags given here override the file's."
        ),
    )
    p.add_argument(
        "--config",
        metavar="FILE.toml",
        help="an experiment file: keys are these flags without their dashes (eval-every = 1000, "
        'agents = ["td3", "sac"], force = true); the command line overrides them',
    )
    add_arguments(p)
    p.set_defaults(func=_cmd_run)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """`run`'s flags (also an experiment file's keys: `viac_bench.run.experiment`), one per field of
    `RunRequest` (and `--dry-run` and `--yes`, which are this invocation's). Every default is None, so that a
    flag left out can be told from one given: what it means then is `RunRequest`'s default (or the help's
    words)."""
    p.add_argument("--suite", help="suite name (see `viac-bench list suites`); required, here or in --config")
    p.add_argument("--tasks", nargs="+", metavar="TASK", help="only these tasks (id or short name)")
    p.add_argument(
        "--agents", nargs="+", metavar="SPEC", help="agent specs (default: the suite's comparison)"
    )
    seeds = p.add_mutually_exclusive_group()
    seeds.add_argument("--seeds", type=int, metavar="N", help="seeds 0..N-1 (default: the preset's)")
    seeds.add_argument("--seed-list", metavar="S,S,...", help="these seeds, e.g. 0,1,5")
    p.add_argument("--preset", choices=PRESETS, help="budget preset (default: the suite's, paper)")
    p.add_argument(
        "--her",
        metavar="SPEC",
        help="hindsight relabeling on the goal-conditioned tasks: future[:k=K], final[:k=K], episode[:k=K] "
        "(k/(k+1) of each batch relabeled, default k=4) or none (default: each task's own; sparse: future)",
    )
    p.add_argument("--steps", type=int, metavar="N", help="env steps per run (overrides the preset)")
    p.add_argument("--eval-every", type=int, metavar="N", help="env steps between evaluations")
    p.add_argument("--eval-episodes", type=int, metavar="K", help="episodes per evaluation")
    p.add_argument(
        "--task-budget",
        action="append",
        metavar="TASK:KEY=N,...",
        help="one task's budget, over the preset and the flags above: steps, eval-every, eval-episodes, "
        "learning-starts (e.g. FetchReach:steps=10000,eval-every=1000); repeatable, one task each",
    )
    p.add_argument(
        "--learning-starts",
        type=int,
        metavar="N",
        help="env steps of random actions before updates (default: the preset's, else the agent's 10000)",
    )
    p.add_argument(
        "--workers",
        type=int,
        metavar="W",
        help="parallel runs (default: min(cores, runs); ray: what the cluster fits)",
    )
    p.add_argument(
        "--torch-threads",
        type=int,
        metavar="T",
        help="torch threads per worker (default: cores/W; ray: the CPUs a run holds)",
    )
    p.add_argument("--executor", help="where runs execute: local (default) or ray")
    p.add_argument(
        "--vectorize-seeds",
        metavar="S|auto",
        help="train up to S seeds of the same (task, agent) in one process, their networks batched on a "
        "leading axis (each seed is still its own run in the store); default auto: as many as keep every "
        "local worker busy (1 with --executor ray); 1: one run per process",
    )
    p.add_argument(
        "--env-workers",
        type=int,
        metavar="N",
        help="step each job's envs in worker processes, one per env (gymnasium's AsyncVectorEnv), at most N "
        "stepping at once; the records are the same as in-process ones (default 0: the envs step in the "
        "job's own process)",
    )
    p.add_argument(
        "--device",
        help="torch device of training: auto (default: CUDA when torch sees a GPU, else the CPU), cpu, cuda, "
        "cuda:N; not part of a run's identity, recorded in its provenance",
    )
    p.add_argument(
        "--max-retries",
        type=int,
        metavar="N",
        help="restart a run whose worker died (SIGKILL, OOM, a lost node) from its last checkpoint up to N "
        "times before marking it failed (default 2)",
    )
    ray = p.add_argument_group("ray executor (pip install 'viac-bench[ray]'; see docs/ray.md)")
    ray.add_argument(
        "--ray-address",
        metavar="auto|HOST:PORT",
        help="connect to this running Ray cluster (default: start a Ray instance on this machine)",
    )
    ray.add_argument("--cpus-per-run", type=float, metavar="C", help="CPUs each run holds (default 1)")
    ray.add_argument("--gpus-per-run", type=float, metavar="G", help="GPUs each run holds (default 0)")
    p.add_argument("--store", help=f"results file (default {DEFAULT_STORE})")
    p.add_argument("--checkpoint-dir", help="checkpoint folder (default: checkpoints/ beside the store)")
    p.add_argument("--checkpoint-every", type=int, metavar="N", help="env steps between checkpoints")
    # Every switch has its negation, so the command line can turn off what an experiment file turned on.
    p.add_argument(
        "--keep-checkpoints",
        action=argparse.BooleanOptionalAction,
        help="keep completed runs' last checkpoints (default: removed)",
    )
    p.add_argument(
        "--force",
        action=argparse.BooleanOptionalAction,
        help="rerun completed runs (their results are replaced; default: skipped)",
    )
    p.add_argument(
        "--dry-run",
        action="store_true",
        help="print the plan and its ETA, then exit: nothing is created, nothing starts (the store is read "
        "where it exists)",
    )
    p.add_argument(
        "-y",
        "--yes",
        action="store_true",
        help="start a plan of more than a day without asking (at a terminal, run asks first; scripts and "
        "pipes are never asked)",
    )
    probe = p.add_mutually_exclusive_group()
    probe.add_argument(
        "--no-probe", action="store_true", default=None, help="skip the timing probe behind the ETA"
    )
    probe.add_argument("--probe", dest="no_probe", action="store_false", help="time the probe (default)")
    p.add_argument(
        "--log-every", type=float, metavar="S", help="seconds between log lines (non-TTY; default 30)"
    )
    p.add_argument(
        "--track",
        action="append",
        choices=TRACKERS,
        help="also log every run's training metrics, evaluations and config to tensorboard (event files) "
        "or wandb (offline unless WANDB_MODE says otherwise), under the store's folder, with SB3's tags "
        "(docs/tracking.md); repeatable",
    )
    p.add_argument(
        "--track-every",
        type=int,
        metavar="N",
        help="updates between the training metrics --track logs (default 100, as CleanRL's td3 logs its "
        "losses); not part of a run's identity",
    )
