"""`viac-bench run`: a suite x agents x seeds, stored, resumable, on local workers (or another executor).

Every flag is validated before any run starts or anything stored changes; a bad one is one line, exit 2.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import fcntl
import importlib
import os
import sys
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from viac_bench import registry
from viac_bench.api import PRESETS, Budget, Suite, TaskSpec
from viac_bench.errors import UsageError
from viac_bench.store import DEFAULT_STORE, Store


def _positive(name: str, value: int | None) -> None:
    if value is not None and value <= 0:
        raise UsageError(f"{name} must be > 0, got {value}")


def parse_seeds(seeds: int | None, seed_list: str | None, default: int) -> list[int]:
    if seeds is not None and seed_list is not None:
        raise UsageError("give --seeds N or --seed-list, not both")
    if seed_list is not None:
        try:
            out = [int(s) for s in seed_list.split(",") if s.strip()]
        except ValueError as exc:
            raise UsageError(
                f"--seed-list {seed_list!r} must be comma-separated integers, e.g. 0,1,2"
            ) from exc
        if not out:
            raise UsageError("--seed-list is empty; e.g. --seed-list 0,1,2")
        if len(set(out)) != len(out):
            raise UsageError(f"--seed-list {seed_list!r} repeats a seed")
    else:
        n = default if seeds is None else seeds
        if n <= 0:
            raise UsageError(f"--seeds must be > 0, got {n}")
        out = list(range(n))
    bad = [s for s in out if s < 0]
    if bad:
        raise UsageError(f"seeds must be >= 0, got {bad[0]}")
    return out


@dataclasses.dataclass
class Plan:
    suite: Suite
    tasks: list[TaskSpec]
    agents: list[Any]
    seeds: list[int]
    preset: str
    overrides: dict[str, int]
    her: dict[str, str | None] = dataclasses.field(default_factory=dict)
    """Each task's canonical HER spec by task id (None: off); see `viac_bench.her.for_tasks`."""

    def budget_for(self, task: TaskSpec) -> Budget:
        return dataclasses.replace(self.suite.budget(self.preset, task), **self.overrides)

    def her_for(self, task: TaskSpec) -> str | None:
        return self.her.get(task.id)

    def her_text(self) -> str:
        """The plan line's HER part: which spec runs on how many tasks (empty when HER is off)."""
        on: dict[str, int] = {}
        for spec in self.her.values():
            if spec is not None:
                on[spec] = on.get(spec, 0) + 1
        return "".join(f"; HER {spec} on {n} task(s)" for spec, n in sorted(on.items()))


def make_plan(args: argparse.Namespace) -> Plan:
    """Validate every flag (nothing is run or stored yet) and resolve names."""
    from viac_bench import agentspec
    from viac_bench import her as her_

    suite = registry.get_suite(args.suite)
    preset = args.preset or suite.default_preset
    if preset not in suite.presets:
        raise UsageError(f"unknown preset {preset!r}; valid: {', '.join(suite.presets)}")
    tasks = [suite.task(t) for t in args.tasks] if args.tasks else list(suite.tasks)
    if len({t.id for t in tasks}) != len(tasks):
        raise UsageError("--tasks names one task twice")
    for t in tasks:
        missing = t.missing_requirements()
        if missing:
            raise UsageError(
                f"task {t.id} needs {', '.join(missing)}, which is not installed; install: {t.install}"
            )
    agents = [agentspec.parse(a) for a in (args.agents or suite.comparison(preset))]
    canon = [a.canonical for a in agents]
    dupes = sorted({c for c in canon if canon.count(c) > 1})
    if dupes:
        raise UsageError(f"--agents names {dupes[0]!r} twice (as canonical specs)")
    for name in ("steps", "eval_every", "eval_episodes"):
        _positive("--" + name.replace("_", "-"), getattr(args, name))
    overrides = {k: getattr(args, k) for k in ("steps", "eval_every", "eval_episodes") if getattr(args, k)}
    if args.learning_starts is not None:
        if args.learning_starts < 0:
            raise UsageError(f"--learning-starts must be >= 0, got {args.learning_starts}")
        overrides["learning_starts"] = args.learning_starts
    default_seeds = suite.presets[preset].seeds
    seeds = parse_seeds(args.seeds, args.seed_list, default_seeds)
    her = her_.for_tasks(tasks, getattr(args, "her", None), tasks_named=bool(args.tasks))
    return Plan(suite, tasks, agents, seeds, preset, overrides, her)


@contextmanager
def store_lock(path: Path) -> Iterator[None]:
    """One driver per store: a second `viac-bench run` on the same store is refused, not interleaved."""
    lock = path.with_name(path.name + ".lock")
    fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError as exc:
            other = os.pread(fd, 64, 0).decode(errors="replace").strip() or "?"
            raise UsageError(
                f"another viac-bench run (pid {other}) is using the store {str(path)!r}"
            ) from exc
        os.ftruncate(fd, 0)
        os.pwrite(fd, str(os.getpid()).encode(), 0)
        yield
    finally:
        os.close(fd)


def _executor_class(args: argparse.Namespace) -> Any:
    """The class `--executor` names, with its own flags checked (before anything is stored)."""
    from viac_bench.executors import EXECUTORS

    name = args.executor
    if name not in EXECUTORS:
        raise UsageError(f"unknown executor {name!r}; valid: {', '.join(EXECUTORS)}")
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers must be >= 1, got {args.workers}")
    if args.max_retries < 0:
        raise UsageError(f"--max-retries must be >= 0, got {args.max_retries}")
    if name != "ray":
        ray_flags = {"--ray-address": args.ray_address, "--cpus-per-run": args.cpus_per_run}
        ray_flags["--gpus-per-run"] = args.gpus_per_run
        given = [flag for flag, value in ray_flags.items() if value is not None]
        if given:
            raise UsageError(f"{given[0]} needs --executor ray")
    module, cls_name = EXECUTORS[name].split(":")
    cls = getattr(importlib.import_module(module), cls_name)
    check = getattr(cls, "check_args", None)
    if check is not None:
        check(args)
    return cls


def _vectorize_seeds(args: argparse.Namespace, agents: Sequence[Any]) -> int:
    """`--vectorize-seeds`, checked: >= 1, and every agent's algorithm able to hold a seed axis."""
    size = args.vectorize_seeds
    if size < 1:
        raise UsageError(f"--vectorize-seeds must be >= 1, got {size}")
    if size > 1:
        unable = sorted({a.algorithm for a in agents if not a.supports_seed_axis})
        if unable:
            able = sorted({a.algorithm for a in agents if a.supports_seed_axis})
            raise UsageError(
                f"--vectorize-seeds {size}: algorithm(s) {', '.join(unable)} cannot batch seeds (their class "
                f"does not set supports_seed_axis); able here: {', '.join(able) or 'none'}; use "
                "--vectorize-seeds 1 for them"
            )
    return size


def _device(args: argparse.Namespace, agents: Sequence[Any]) -> str:
    """--device checked before anything runs: spelled validly; with the local executor also present on this
    machine (`auto` resolved here) and supported by every agent (Ray workers resolve `auto` themselves)."""
    from viac_bench import devices

    device = devices.check(args.device)
    if args.executor == "local":
        device = devices.resolve(device)
    if device not in ("auto", "cpu"):
        unable = sorted({a.algorithm for a in agents if not a.supports_device})
        if unable:
            raise UsageError(
                f"--device {device}: agent(s) {', '.join(unable)} train on the CPU only; valid for them: cpu"
            )
    return device


def _cmd_run(args: argparse.Namespace) -> int:
    from viac_bench import runner
    from viac_bench.progress import make_reporter, probe_eta

    plan = make_plan(args)
    executor_class = _executor_class(args)
    store_path = Path(args.store)
    specs = runner.grid(plan.suite.name, plan.tasks, plan.agents, plan.seeds, plan.budget_for, plan.her_for)
    vectorize = _vectorize_seeds(args, plan.agents)
    device = _device(args, plan.agents)
    with Store(store_path) as store, store_lock(store_path), contextlib.ExitStack() as cleanup:
        done = {s.key for s in specs if (r := store.run(s.key)) is not None and r.status == "completed"}
        todo = [s for s in specs if args.force or s.key not in done]
        checkpoint_dir = (
            Path(args.checkpoint_dir) if args.checkpoint_dir else store_path.parent / "checkpoints"
        )
        jobs = runner.group_seeds(todo, vectorize, checkpoint_dir)
        executor = executor_class.from_args(args, len(jobs))
        if hasattr(executor, "close"):  # e.g. the Ray instance a RayExecutor started
            cleanup.callback(executor.close)
        workers, threads = executor.workers, executor.torch_threads
        options = runner.RunOptions(
            checkpoint_dir=checkpoint_dir,
            checkpoint_every=args.checkpoint_every,
            torch_threads=threads,
            keep_checkpoints=args.keep_checkpoints,
            vectorize_seeds=vectorize,
            device=device,
        )
        cluster = getattr(executor, "cluster", "")
        if cluster:
            print(cluster, flush=True)
        total_steps = sum(s.budget.steps for s in specs)
        # the probe times unbatched runs, so it says nothing about batched seeds
        eta = probe_eta(todo, workers, threads) if todo and not args.no_probe and vectorize == 1 else None
        print(
            f"plan: {len(specs)} runs ({len(plan.tasks)} tasks x {len(plan.agents)} agents x "
            f"{len(plan.seeds)} seeds, preset {plan.preset}), {total_steps:,} env steps; "
            f"{len(done)} already complete{' (rerun: --force)' if args.force and done else ''}, "
            f"{len(todo)} to run"
            + (f" as {len(jobs)} job(s) of up to {vectorize} seeds" if vectorize > 1 else "")
            + f" on {workers} {args.executor} worker(s) x {threads} torch thread(s), device {device}"
            + plan.her_text()
            + (f"; ETA {eta}" if eta else ""),
            flush=True,
        )
        reporter = make_reporter(todo, interval=args.log_every, stream=sys.stdout)
        t0 = time.time()
        try:
            summary = runner.drive(specs, store, executor, options, force=args.force, reporter=reporter)
        finally:
            reporter.close()
        _print_summary(summary, specs, time.time() - t0)
        return 0 if summary.ok else 1


def _print_summary(summary: Any, specs: Sequence[Any], seconds: float) -> None:
    labels = {s.key: s.label for s in specs}
    print(
        f"summary: {len(summary.completed)} completed, {len(summary.failed)} failed, "
        f"{len(summary.interrupted)} interrupted, {len(summary.skipped)} skipped (already complete) "
        f"in {seconds:.0f} s"
    )
    for key, error in summary.failed.items():
        print(f"  failed {key} ({labels[key]}): {error}")
    for key in summary.interrupted:
        print(f"  interrupted {key} ({labels[key]}): resumes at the next `viac-bench run`")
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
            "(--force reruns them); unfinished ones resume from their last checkpoint."
        ),
    )
    p.add_argument("--suite", required=True, help="suite name (see `viac-bench list suites`)")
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
    p.add_argument("--executor", default="local", help="where runs execute: local (default) or ray")
    p.add_argument(
        "--vectorize-seeds",
        type=int,
        default=1,
        metavar="S",
        help="train up to S seeds of the same (task, agent) in one process, their networks batched on a "
        "leading axis (each seed is still its own run in the store; default 1: one run per process)",
    )
    p.add_argument(
        "--device",
        default="auto",
        help="torch device of training: auto (default: CUDA when torch sees a GPU, else the CPU), cpu, cuda, "
        "cuda:N; not part of a run's identity, recorded in its provenance",
    )
    p.add_argument(
        "--max-retries",
        type=int,
        default=2,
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
    p.add_argument("--store", default=str(DEFAULT_STORE), help=f"results file (default {DEFAULT_STORE})")
    p.add_argument("--checkpoint-dir", help="checkpoint folder (default: checkpoints/ beside the store)")
    p.add_argument("--checkpoint-every", type=int, metavar="N", help="env steps between checkpoints")
    p.add_argument("--keep-checkpoints", action="store_true", help="keep completed runs' last checkpoints")
    p.add_argument("--force", action="store_true", help="rerun completed runs (their results are replaced)")
    p.add_argument("--no-probe", action="store_true", help="skip the timing probe behind the ETA")
    p.add_argument(
        "--log-every", type=float, default=30.0, metavar="S", help="seconds between log lines (non-TTY)"
    )
    p.set_defaults(func=_cmd_run)
