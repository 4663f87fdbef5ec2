"""Helpers shared by the runner's end-to-end tests (local and Ray executors): tiny budgets, spec grids,
driving a grid into a fresh store, and a short real `viac-bench run`."""

from __future__ import annotations

import json
import os
import sqlite3
import subprocess
import sys
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path

import pytest

from viac_bench.contracts import Budget
from viac_bench.core import agentspec, registry
from viac_bench.run.driver import drive
from viac_bench.run.executors.local import LocalExecutor
from viac_bench.run.executors.ray import ray_installed
from viac_bench.run.plan import RunOptions, grid

needs_ray = pytest.mark.skipif(not ray_installed(), reason="Ray is the viac-bench[ray] extra")
#: Parametrize a test over both executors (the Ray one where the extra is installed).
EXECUTORS = ["local", pytest.param("ray", marks=needs_ray)]

TINY = Budget(steps=600, eval_every=300, eval_episodes=1, seeds=1, learning_starts=200)
PENDULUM = registry.get_task("classic/Pendulum-v1")

#: A short real run: Pendulum, td3, one seed, 2000 steps, an evaluation every 200, learning from step 399
#: (the tests cut the steps down to 400 or 600; a run that never updates is refused).
RUN_ARGS = [
    "--suite",
    "classic",
    "--tasks",
    "Pendulum",
    "--agents",
    "td3",
    "--seeds",
    "1",
    "--steps",
    "2000",
    "--eval-every",
    "200",
    "--eval-episodes",
    "1",
    "--learning-starts",
    "399",
    "--workers",
    "1",
    "--no-probe",
]


def sized(algo: str, width: int) -> str:
    """`algo` with networks `width` wide, for fast tests: its `hidden` (td3, sac, ddpg: `hidden=WxW`), or
    every width td7 has."""
    import dataclasses

    fields = {f.name for f in dataclasses.fields(registry.agents.get(algo).config)}
    if "hidden" in fields:
        return f"{algo}:hidden={width}x{width}"
    widths = [n for n in ("zs_dim", "encoder_hidden", "critic_hidden", "actor_hidden") if n in fields]
    if not widths:
        raise ValueError(f"sized: no width field known for {algo} (fields: {sorted(fields)})")
    return f"{algo}:" + ",".join(f"{n}={width}" for n in widths)


def specs(tasks, agents=("td3",), seeds=(0,), budget=TINY):
    return grid("classic", list(tasks), [agentspec.parse(a) for a in agents], list(seeds), lambda t: budget)


def drive_into_store(tmp_path: Path, specs, workers=2, *, executor=None, reporter=None, options=None, **kw):
    """Drive `specs` (default: on a `LocalExecutor` of `workers`) into `tmp_path/r.db`; returns the summary,
    the runs, the evaluations and the store's integrity check."""
    from viac_bench.results.store import Store

    with Store(tmp_path / "r.db") as store:
        options = options or RunOptions(checkpoint_dir=tmp_path / "ckpt", torch_threads=1)
        summary = drive(specs, store, executor or LocalExecutor(workers), options, reporter=reporter, **kw)
        return summary, store.runs(), store.evaluations(), store.integrity_check()


def popen_run(store: Path, *extra: str) -> subprocess.Popen:
    """A real `viac-bench run` of `RUN_ARGS` in its own session (so a test can signal its whole group)."""
    exe = Path(sys.executable).with_name("viac-bench")
    return subprocess.Popen(
        [str(exe), "run", *RUN_ARGS, "--store", str(store), *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )


def read_store(db: Path, sql: str, *args: object) -> list[tuple]:
    """Rows of `sql` from the store at `db`, opened read-only (it never blocks on a running driver, never
    writes); none while the store or its tables do not exist yet."""
    if not db.exists():
        return []
    con = sqlite3.connect(f"{db.resolve().as_uri()}?mode=ro", uri=True)
    try:
        return con.execute(sql, args).fetchall()
    except sqlite3.OperationalError:
        return []
    finally:
        con.close()


def eval_steps(db: Path) -> list[int]:
    return [s for (s,) in read_store(db, "SELECT step FROM evaluations ORDER BY step")]


def setup_extras() -> set[str]:
    """The extras of the root distribution that scripts/setup.sh installs (`-e '.[dev,ray,...]'`)."""
    import re

    setup = Path(__file__).resolve().parents[1] / "scripts" / "setup.sh"
    (extras,) = re.findall(r"-e '\.\[([\w,-]+)\]'", setup.read_text())
    return set(extras.split(","))


#: Runs `viac_bench.cli.main.main` (what the `viac-bench` console script calls) once per case, in this one
#: process, each case with its own stdout, stderr, warning state and environment variables; writes
#: [exit status, stdout, stderr, seconds] per case as JSON to argv[1]. An exception escaping `main` is
#: printed as the console script would print it (a traceback on stderr, exit status 1).
_BATCH = """
import contextlib, io, json, os, sys, time, traceback, warnings
from viac_bench.cli.main import main
results = []
for argv, env in json.load(sys.stdin):
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    out, err = io.StringIO(), io.StringIO()
    t = time.time()
    with warnings.catch_warnings(), contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else int(exc.code is not None)
        except BaseException:
            traceback.print_exc()
            code = 1
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v
    results.append([code, out.getvalue(), err.getvalue(), time.time() - t])
with open(sys.argv[1], "w") as f:
    json.dump(results, f)
"""


def cli_batch(
    calls: Sequence[Sequence[str]], env: Mapping[str, str] | None = None
) -> list[subprocess.CompletedProcess[str]]:
    """The `viac-bench` commands `calls`, each as `conftest.cli` would run it, but all in one real
    subprocess: for commands refused before they start anything, or read-only ones, where starting the
    interpreter and importing torch once per command would cost far more than the command. Each result's
    `args` is [command..., seconds it took]."""
    with tempfile.TemporaryDirectory(prefix="vb-batch-") as folder:
        dest = Path(folder) / "results.json"
        full = dict(os.environ)
        full.setdefault("OMP_WAIT_POLICY", "PASSIVE")
        proc = subprocess.run(
            [sys.executable, "-c", _BATCH, str(dest)],
            input=json.dumps([[list(c), dict(env or {})] for c in calls]),
            capture_output=True,
            text=True,
            env=full,
            timeout=300,
            check=False,
        )
        assert proc.returncode == 0 and dest.exists(), proc.stdout + proc.stderr
        results = json.loads(dest.read_text())
    return [
        subprocess.CompletedProcess([*c, seconds], code, out, err)
        for c, (code, out, err, seconds) in zip(calls, results, strict=True)
    ]


def refused_in_one_batch(
    folder: Path, calls: Sequence[Sequence[str]]
) -> list[tuple[Path, subprocess.CompletedProcess[str]]]:
    """`calls` (commands that must be refused), each given a store path of its own under `folder` (`--store`
    appended), all run by one `cli_batch`: (store, result) pairs, in the order of `calls`."""
    stores = [folder / f"{i}.db" for i in range(len(calls))]
    procs = cli_batch([[*call, "--store", str(db)] for call, db in zip(calls, stores, strict=True)])
    return list(zip(stores, procs, strict=True))


def declare_run(
    store,
    key: str,
    *,
    seed: int = 0,
    task_id: str = "classic/Pendulum-v1",
    agent: str = "td3",
    config: Mapping[str, object] | None = None,
    budget: Mapping[str, int] | None = None,
) -> None:
    """Declare a run in `store` as the driver does (`Store.upsert_run`; classic suite, this machine's
    provenance): the rows a store test writes its evaluations and statuses under."""
    from viac_bench.run.provenance import provenance

    store.upsert_run(
        key=key,
        suite="classic",
        task_id=task_id,
        task_version=1,
        agent=agent,
        config=dict({"lr": 3e-4} if config is None else config),
        seed=seed,
        budget=dict(budget or {"steps": 2000, "eval_every": 1000, "eval_episodes": 2}),
        provenance=provenance(),
    )


def fuzz_settings(examples: int):
    """hypothesis settings of the fuzzers: `examples` examples, derandomized (the same ones every run, so CI
    is reproducible); `VIAC_BENCH_FUZZ_EXAMPLES=N` and `VIAC_BENCH_FUZZ_SEED` search further."""
    from hypothesis import HealthCheck, settings

    return settings(
        max_examples=int(os.environ.get("VIAC_BENCH_FUZZ_EXAMPLES", str(examples))),
        deadline=None,
        derandomize="VIAC_BENCH_FUZZ_SEED" not in os.environ,
        suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
        database=None,
    )
