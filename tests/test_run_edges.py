"""Sharp edges of `viac-bench run`: a run that would never update, an ETA of months, progress lines that
paired a step with an older evaluation (and batched seeds that lagged their batch)."""

from __future__ import annotations

import io
import os
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from run_helpers import refused_in_one_batch

from viac_bench.contracts import Budget
from viac_bench.core import agentspec, registry
from viac_bench.run.events import EvalRecord, Evaluated, Finished, Started, Trained, TrainRecord
from viac_bench.run.plan import RunGroup, build_plan, grid
from viac_bench.run.progress import (
    LONG_PLAN_LEVERS,
    PlainReporter,
    Rates,
    eta_text,
    fmt_duration,
    long_plan_levers,
    ranked_levers,
)
from viac_bench.run.request import RunRequest

# --- learning_starts >= steps ----------------------------------------------------------------------------


NEVER_UPDATES = [
    (  # the case a user hit: Pendulum's paper budget learns from step 10000
        ["--steps", "10000"],
        "td3 on classic/Pendulum-v1 would never update: learning_starts=10000 (preset paper) is not "
        "below steps=10000 (--steps); give --learning-starts N with N < 10000 "
        "(e.g. --learning-starts 1000)",
    ),
    (
        ["--preset", "quick", "--steps", "800"],
        "learning_starts=1000 (preset quick) is not below steps=800 (--steps)",
    ),
    (
        ["--steps", "3000", "--learning-starts", "3000"],
        "learning_starts=3000 (--learning-starts) is not below steps=3000 (--steps)",
    ),
]
BASE = ["run", "--suite", "classic", "--tasks", "Pendulum", "--agents", "td3", "--no-probe"]
#: The agent's own default (no budget sets learning_starts): checked by the last test of this section.
AGENT_DEFAULT = ["run", "--suite", "mujoco", "--agents", "sac", "--steps", "5000"]


@pytest.fixture(scope="module")
def refusals(tmp_path_factory: pytest.TempPathFactory) -> list[tuple[Path, subprocess.CompletedProcess]]:
    """The runs below that must never update, refused in one subprocess (`cli_batch`): NEVER_UPDATES in
    order, then AGENT_DEFAULT; each with a store path of its own."""
    folder = tmp_path_factory.mktemp("never-update")
    calls = [[*BASE, *args] for args, _ in NEVER_UPDATES] + [AGENT_DEFAULT]
    return refused_in_one_batch(folder, calls)


@pytest.mark.slow
@pytest.mark.parametrize(("args", "needle"), NEVER_UPDATES)
def test_a_run_that_would_never_update_is_refused(
    refusals: list[tuple[Path, subprocess.CompletedProcess]], args: list[str], needle: str
) -> None:
    store, proc = refusals[NEVER_UPDATES.index((args, needle))]
    assert proc.returncode == 2 and needle in proc.stderr, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and "Traceback" not in proc.stderr
    assert not store.exists()


@pytest.mark.slow
def test_the_agents_own_default_is_named_when_no_budget_sets_learning_starts(
    refusals: list[tuple[Path, subprocess.CompletedProcess]],
) -> None:
    _, proc = refusals[-1]
    assert proc.returncode == 2, proc.stderr
    assert "learning_starts=10000 (sac's default) is not below steps=5000 (--steps)" in proc.stderr


@pytest.mark.parametrize("suite", registry.suites.names())
def test_every_preset_of_every_suite_lets_its_default_agents_learn(suite: str) -> None:
    s = registry.get_suite(suite)
    for preset in s.presets:
        for task in s.tasks:
            budget = s.budget(preset, task)
            for spec in s.default_agents:
                starts = budget.learning_starts_for(agentspec.parse(spec).config)
                assert starts < budget.steps, (suite, preset, task.id, spec)


def test_the_refusal_names_what_set_the_learning_start() -> None:
    """The precedence the loop applies (`Budget.learning_starts_for`: the budget's, else the agent's) and
    the plan's own (a task's --task-budget over the plan-wide flag over the preset), as the refusal names
    them."""

    def starts(suite: str, agent: str, **fields: Any) -> tuple[int, str]:
        plan = build_plan(RunRequest(suite, agents=(agent,), **fields))
        (task, *_), (spec,) = plan.tasks, plan.agents
        return plan.learning_starts(task, spec)

    pendulum = {"tasks": ("Pendulum",)}
    assert starts("classic", "td3", **pendulum) == (10_000, "preset paper")
    assert starts("classic", "td3", **pendulum, preset="quick") == (1_000, "preset quick")
    assert starts("classic", "td3", **pendulum, learning_starts=50) == (50, "--learning-starts")
    budget = ("Pendulum:learning-starts=7",)
    assert starts("classic", "td3", **pendulum, learning_starts=50, task_budget=budget) == (
        7,
        "--task-budget",
    )
    assert starts("mujoco", "sac") == (10_000, "sac's default")  # no budget of the suite sets it


# --- the ETA ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("seconds", "text"),
    [
        (40, "~40 s"),
        (12 * 60, "~12 min"),
        (5 * 3600 + 20 * 60, "~5 h 20 min"),
        (3 * 3600, "~3 h"),
        (6820.7 * 3600, "~284 d 5 h"),  # what the sparse suite's paper plan printed as "~6820.7 h"
        (2 * 86400, "~2 d"),
    ],
)
def test_durations_read_in_days_hours_and_minutes(seconds: float, text: str) -> None:
    assert fmt_duration(seconds) == text


def test_a_plan_longer_than_a_day_says_so_and_names_the_levers() -> None:
    assert eta_text(3600) == "~60 min (timing probe)"
    long = eta_text(3 * 86400)
    assert long.startswith("~3 d (timing probe); more than a day: ")
    for lever in ("--preset quick", "--vectorize-seeds", "--executor ray"):
        assert lever in long and lever in LONG_PLAN_LEVERS


def test_the_levers_leave_out_what_the_plan_already_does() -> None:
    """A long plan already at the quick preset, seeds batched, is told of smoke and Ray, not of quick and
    batching; at smoke (or under --steps) of --steps; on Ray of more nodes."""
    quick = long_plan_levers(["smoke"], batched=True, executor="local")
    assert quick == "fewer steps with --preset smoke, more machines with --executor ray"
    assert long_plan_levers([], batched=False, executor="ray") == (
        "fewer steps with --steps N, seeds batched in one process with --vectorize-seeds S, "
        "more nodes in the Ray cluster"
    )
    assert eta_text(2 * 86400, quick).endswith(f"more than a day: {quick}")


def test_a_long_plans_levers_are_ranked_by_the_eta_each_gives() -> None:
    """From the probe's rates, each alternative plan is timed: the best of each family, shortest first, with
    its ETA; an alternative with a seed group size the probe did not measure is not timed."""
    pendulum, mc = (
        registry.get_task("classic/Pendulum-v1"),
        registry.get_task("classic/MountainCarContinuous-v1"),
    )
    budget = Budget(steps=100_000, eval_every=50_000, eval_episodes=1, seeds=1, learning_starts=0)

    def jobs(agents: tuple[str, ...], tasks=(pendulum, mc), seeds=(0, 1)) -> list:
        return grid(
            "classic", list(tasks), [agentspec.parse(a) for a in agents], list(seeds), lambda t: budget
        )

    # an update of td3+bon costs 20 of td3's; an env step and an action cost nothing beside them
    rates = Rates({pendulum.id: 0.0, mc.id: 0.0}, {("td3", 1): (1.0, 0.0), ("td3+bon", 1): (20.0, 0.0)})
    both = jobs(("td3", "td3+bon"))
    assert rates.eta(both, workers=1) == pytest.approx(4 * 100_000 * 1.0 + 4 * 100_000 * 20.0)
    families = [
        [
            ("without td3 (--agents td3+bon)", jobs(("td3+bon",))),
            ("without td3+bon (--agents td3)", jobs(("td3",))),
        ],
        [("without MountainCarContinuous (--tasks Pendulum)", jobs(("td3", "td3+bon"), tasks=(pendulum,)))],
        [("--vectorize-seeds 2", [])],  # no jobs: not a plan
    ]
    text = ranked_levers(rates, 1, families, "also this")
    td3_only, half = 4 * 100_000 * 1.0, 2 * 100_000 * 21.0
    assert text == (
        f"without td3+bon (--agents td3) gives {fmt_duration(td3_only)}; "
        f"without MountainCarContinuous (--tasks Pendulum) gives {fmt_duration(half)}; also also this"
    )
    group = RunGroup(tuple(jobs(("td3",), tasks=(pendulum,))))
    assert not rates.covers([group])  # (td3, 2 seeds) was not measured
    assert ranked_levers(rates, 1, [[("batched", [group])]], "x") is None


@pytest.mark.slow
def test_the_plan_line_of_a_months_long_plan(tmp_path: Path) -> None:
    """The paper's DMC budget for one task (3M steps x 5 agents x 20 seeds): the real plan line, probe and
    all; the run is stopped as soon as the line is out."""
    exe = Path(sys.executable).with_name("viac-bench")
    args = ["run", "--suite", "dmc", "--tasks", "cheetah-run", "--store", str(tmp_path / "r.db")]
    p = subprocess.Popen(
        [str(exe), *args], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True
    )
    try:
        assert p.stdout is not None
        line = ""
        for line in p.stdout:
            if line.startswith("plan:"):
                break
    finally:
        os.killpg(p.pid, signal.SIGKILL)
        p.wait()
    assert line.startswith("plan: 100 runs"), line
    eta = line.split("; ETA ", 1)[1]
    assert " d" in eta.split("(timing probe)")[0], eta  # days, not thousands of hours
    # the seeds are batched by default (`--vectorize-seeds auto`), so batching is not offered as a lever;
    # the levers that shorten it come with the ETA each gives, the one no probe times last
    assert " seeds on " in line, line
    levers = eta.split("more than a day: ", 1)[1]
    assert "--preset quick gives ~" in levers and "--preset smoke gives ~" in levers, levers
    assert "without td3+bon" in levers and "--vectorize-seeds" not in levers, levers
    assert levers.rstrip().endswith("; also more machines with --executor ray"), levers


# --- progress lines --------------------------------------------------------------------------------------


def _train(step: int) -> TrainRecord:
    return TrainRecord(step, step, step // 200, {}, None, 500.0, 1.0)


def _eval(step: int, ret: float) -> EvalRecord:
    return EvalRecord(step, step, [ret], [200], None, 0.0, 1.0)


def test_lines_pair_each_step_with_its_own_evaluation_and_batched_seeds_move_together() -> None:
    """Two seeds trained in one process report seed by seed, and at an evaluation step the training record
    comes first: a block printed in between showed seed 0's new step with its old evaluation, and seed 1 a
    step behind. A batch's lines move on only once it is level and evaluated."""
    task = registry.get_task("classic/Pendulum-v1")
    budget = Budget(4000, 2000, 1, 2, learning_starts=100)
    runs = grid("classic", [task], [agentspec.parse("td3")], [0, 1], lambda t: budget)
    out = io.StringIO()
    reporter = PlainReporter(runs, interval=10.0, stream=out, groups=[[r.key for r in runs]])
    clock = iter(range(0, 1000, 11))  # a block is due at every event
    reporter.clock = lambda: float(next(clock))
    reporter._last = reporter.clock()
    a, b = runs
    events = [
        (a, Started(a.key, "vm", 0, {})),
        (b, Started(b.key, "vm", 0, {})),
        (a, Trained(a.key, _train(1000), 1.0)),
        (b, Trained(b.key, _train(1000), 1.0)),
        (a, Trained(a.key, _train(2000), 2.0)),  # an evaluation step: its evaluation comes next
        (b, Trained(b.key, _train(2000), 2.0)),
        (a, Evaluated(a.key, _eval(2000, -300.0), 2.0)),
        (b, Evaluated(b.key, _eval(2000, -400.0), 2.0)),
    ]
    blocks = []
    for spec, event in events:
        before = out.getvalue()
        reporter.event(spec, event)
        blocks.append(out.getvalue()[len(before) :])
    lines = [sorted(ln.split("] ", 1)[1] for ln in block.splitlines()[1:]) for block in blocks]
    s0, s1 = "  classic/Pendulum-v1 td3 seed 0: ", "  classic/Pendulum-v1 td3 seed 1: "
    at_0 = [s + "0/4000 steps, 0 steps/s, no eval yet" for s in (s0, s1)]
    at_1000 = [s + "1000/4000 steps, 500 steps/s, no eval yet" for s in (s0, s1)]
    assert lines[0] == at_0[:1]
    assert lines[1] == lines[2] == at_0  # seed 0 at 1000 alone: the batch is not level
    assert lines[3] == at_1000
    assert lines[4] == lines[5] == lines[6] == at_1000  # at 2000, but not every evaluation of 2000 is in
    assert lines[7] == [
        s0 + "2000/4000 steps, 500 steps/s, eval -300.0 at step 2000",
        s1 + "2000/4000 steps, 500 steps/s, eval -400.0 at step 2000",
    ]
    reporter.event(a, Finished(a.key, "completed"))
    assert "completed classic/Pendulum-v1 td3 seed 0 (eval -300.0 at step 2000) on vm" in out.getvalue()


def test_the_readmes_first_command_is_the_learning_job_it_describes() -> None:
    """The README's first command parses, passes every check and plans what the README says it does."""
    import shlex

    from conftest import REPO

    from viac_bench.cli.main import build_parser
    from viac_bench.cli.run import resolve_args
    from viac_bench.run.campaign import auto_seed_batch

    readme = (REPO / "README.md").read_text()
    block = readme.split("## Two commands for a newcomer", 1)[1].split("```sh\n", 1)[1].split("\n```", 1)[0]
    run = next(part for part in block.split(" && ") if " run " in part)
    request, _ = resolve_args(build_parser().parse_args(shlex.split(run)[1:]))
    plan = build_plan(request)
    assert [t.id for t in plan.tasks] == ["classic/Pendulum-v1"] and plan.seeds == (0, 1)
    assert [a.canonical for a in plan.agents] == [
        "td3",
        "td3+expectile",
    ] and request.vectorize_seeds == "auto"
    specs = plan.grid()
    assert auto_seed_batch(specs, workers=2) == 2  # the "2 jobs of 2 seeds" the README promises
    budget = plan.budget_for(plan.tasks[0])
    assert (budget.steps, budget.learning_starts, budget.eval_every) == (10_000, 1_000, 1_000)
    assert "4 runs, 40,000 env steps, 2 jobs of 2 seeds" in readme
