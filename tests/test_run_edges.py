"""Sharp edges of `viac-bench run`: a run that would never update, an ETA of months, progress lines that
paired a step with an older evaluation (and batched seeds that lagged their batch)."""

from __future__ import annotations

import dataclasses
import io
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import gymnasium
import pytest
from run_helpers import declare_run, refused_in_one_batch

from viac_bench.contracts import Budget, Normalizer, TaskSpec
from viac_bench.core import agentspec, registry
from viac_bench.run.events import (
    EvalRecord,
    Evaluated,
    Finished,
    Note,
    Started,
    StopPoint,
    Trained,
    TrainRecord,
)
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
def test_the_plan_line_of_a_plan_of_days(tmp_path: Path) -> None:
    """The paper's DMC budget for one task on 3 of its 20 seeds (3M steps x 5 agents x 3 seeds, days on one
    machine): the real plan line, probe and all; the run is stopped as soon as the line is out. (All 20
    seeds give the same line, months long, but the probe then times each agent on 20 batched seeds, which
    takes best-of-64 seconds an update.)"""
    exe = Path(sys.executable).with_name("viac-bench")
    args = [
        "run",
        "--suite",
        "dmc",
        "--tasks",
        "cheetah-run",
        "--seeds",
        "3",
        "--store",
        str(tmp_path / "r.db"),
    ]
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
    assert line.startswith("plan: 15 runs"), line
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


# --- stopping between records ----------------------------------------------------------------------------


class _FixedStart(gymnasium.Wrapper):
    """Every episode starts from the same state, whatever the seed: a task whose reset does not depend on
    it."""

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        return self.env.reset(seed=0)


def _fixed_pendulum(spec: TaskSpec, seed: int) -> gymnasium.Env:
    return _FixedStart(
        gymnasium.make("Pendulum-v1", max_episode_steps=spec.horizon, disable_env_checker=True)
    )


FIXED_PENDULUM = TaskSpec(
    family="test",
    name="FixedPendulum",
    version=1,
    upstream_id="Pendulum-v1",
    builder=_fixed_pendulum,
    horizon=200,
    normalizer=Normalizer(-1500.0, 0.0, "test"),
)
SMALL_TD3 = "td3:hidden=16x16,batch_size=16"
#: Two evaluations, a training record every 100 steps, 200-step episodes: stops at 150 and 250 fall between
#: records and inside the first and the second episode.
STOP_BUDGET = Budget(400, 200, 1, 1, learning_starts=100)


def _results(records: list) -> list[tuple]:
    """What a run stores of its records (its numbers, not its timings)."""
    out: list[tuple] = []
    for _, r in records:
        if isinstance(r, EvalRecord):
            out.append(("eval", r.step, r.updates, r.returns, r.lengths, r.q_bias))
        elif isinstance(r, TrainRecord):
            out.append(("train", r.step, r.updates, r.episodes, r.metrics, r.recent_return))
    return out


def _checkpointed(st: Any, fresh: Any) -> Any:
    """`fresh` (a new state of the same run) loaded with `st`'s state as `torch.save` writes it and the safe
    loader reads it back, as a checkpoint does."""
    import torch

    buf = io.BytesIO()
    torch.save(st.state_dict(), buf)
    buf.seek(0)
    fresh.load_state_dict(torch.load(buf, weights_only=True))
    return fresh


@pytest.mark.parametrize(
    ("task", "stop_at", "continued"),
    [
        (registry.get_task("classic/Pendulum-v1"), 150, True),  # the first episode: replayed from its reset
        (FIXED_PENDULUM, 250, True),  # an autoreset episode of a task whose reset ignores the seed
        (registry.get_task("classic/Pendulum-v1"), 250, False),  # ... of one whose reset does not
    ],
    ids=["first-episode", "seedless-reset", "seeded-reset"],
)
def test_a_run_stopped_between_records_resumes_as_if_it_had_gone_on(
    monkeypatch: pytest.MonkeyPatch, task: TaskSpec, stop_at: int, continued: bool
) -> None:
    """Stopped mid-episode and between two training records, checkpointed through the safe loader and
    resumed: where the episode in progress replays, every later record equals the uninterrupted run's
    bitwise; where it cannot (an unseeded autoreset of a task whose reset draws from the seed), the run
    says so and goes on from a fresh episode."""

    from viac_bench.run import loop

    monkeypatch.setattr(loop, "STOP_POLL_S", 0.0)  # ask at every step: a stop at exactly `stop_at`
    whole = list(loop.train(task, SMALL_TD3, [0], STOP_BUDGET, train_every=100))
    st = loop.new_state(task, SMALL_TD3, 0, STOP_BUDGET)
    first = list(loop.train(task, SMALL_TD3, [0], STOP_BUDGET, train_every=100, state=st,
                            should_stop=lambda: st.step >= stop_at))  # fmt: skip
    assert isinstance(first[-1][1], StopPoint) and first[-1][1].step == stop_at == st.step
    resumed = _checkpointed(st, loop.new_state(task, SMALL_TD3, 0, STOP_BUDGET))
    rest = list(loop.train(task, SMALL_TD3, [0], STOP_BUDGET, train_every=100, state=resumed))
    [note] = [r.message for _, r in rest if isinstance(r, Note)]
    if continued:
        assert (
            note
            == f"the training episode in progress goes on (its {stop_at % 200} steps replayed and matched)"
        )
        assert _results(first) + _results(rest) == _results(whole)
    else:
        assert note.startswith(f"the training env starts a fresh episode at step {stop_at} (a replay of")
        assert _results(first) == [r for r in _results(whole) if r[1] <= stop_at]
        assert _results(rest) != [r for r in _results(whole) if r[1] > stop_at]
    assert resumed.step == STOP_BUDGET.steps and resumed.updates == whole[-1][1].updates


def test_batched_seeds_stopped_at_different_points_of_their_episodes_resume_on_fresh_ones(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Two seeds of a task whose episodes terminate (Hopper falls at a step its seed decides), stopped with
    their episodes in progress at different lengths and resumed from the checkpoint: the run says why it
    starts fresh episodes and goes on to store every evaluation of its budget."""

    from viac_bench.run import loop

    monkeypatch.setattr(loop, "STOP_POLL_S", 0.0)
    task = registry.get_task("mujoco/Hopper-v1")
    seeds = [0, 1]
    st = loop.new_seeds_state(task, SMALL_TD3, seeds, STOP_BUDGET)
    first = list(loop.train(task, SMALL_TD3, seeds, STOP_BUDGET, train_every=100, state=st,
                            should_stop=lambda: st.step >= 150))  # fmt: skip
    assert isinstance(first[-1][1], StopPoint) and st.step == 150
    lengths = [b.episode_step for b in st.buffers]
    assert len(set(lengths)) == 2 and 0 not in lengths  # the case under test: both mid-episode, apart
    resumed = _checkpointed(st, loop.new_seeds_state(task, SMALL_TD3, seeds, STOP_BUDGET))
    rest = list(loop.train(task, SMALL_TD3, seeds, STOP_BUDGET, train_every=100, state=resumed))
    notes = {r.message for _, r in rest if isinstance(r, Note)}
    assert notes == {
        "the training env starts a fresh episode at step 150 (the seeds' episodes began at different steps)"
    }
    assert [b.episode_step for b in resumed.buffers] != lengths  # the cut episodes did not go on
    evals = sorted((seed, r.step) for seed, r in first + rest if isinstance(r, EvalRecord))
    assert evals == [(s, step) for s in seeds for step in (200, 400)]
    assert resumed.step == STOP_BUDGET.steps


def test_a_stop_request_waits_for_the_evaluation_of_its_step_and_never_ends_a_finished_run(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from viac_bench.run import loop

    monkeypatch.setattr(loop, "STOP_POLL_S", 0.0)
    task = registry.get_task("classic/Pendulum-v1")
    st = loop.new_state(task, SMALL_TD3, 0, STOP_BUDGET)
    records = list(
        loop.train(task, SMALL_TD3, [0], STOP_BUDGET, state=st, should_stop=lambda: st.step >= 200)
    )
    assert [type(r).__name__ for _, r in records[-2:]] == ["EvalRecord", "StopPoint"]
    assert records[-1][1].step == records[-2][1].step == 200
    whole = list(loop.train(task, SMALL_TD3, [0], STOP_BUDGET, should_stop=lambda: False))
    assert not any(isinstance(r, StopPoint) for _, r in whole)


# --- progress between records ----------------------------------------------------------------------------


class _Slow(gymnasium.Wrapper):
    """A slow training env (an env step of a few milliseconds, as a physics simulator's); evaluation envs
    (seeded from EVAL_SEED_OFFSET on) step at full speed."""

    def __init__(self, env: gymnasium.Env, delay: float) -> None:
        super().__init__(env)
        self.delay = delay

    def step(self, action: Any) -> Any:
        time.sleep(self.delay)
        return self.env.step(action)


def _slow_pendulum(spec: TaskSpec, seed: int) -> gymnasium.Env:
    from viac_bench_tasks._builders import gym_env

    from viac_bench.run.loop import EVAL_SEED_OFFSET

    env = gym_env(spec, seed)
    return env if seed >= EVAL_SEED_OFFSET else _Slow(env, 0.004)


SLOW_PENDULUM = dataclasses.replace(FIXED_PENDULUM, name="SlowPendulum", builder=_slow_pendulum)


def test_progress_lines_move_between_evaluations_and_the_total_is_their_sum(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """A slow run whose records are 600 env steps apart (one evaluation, at the end; no training record
    before it): its worker reports its step between them, the plain block shows it, and the overall
    percentage is the lines' sum."""
    from viac_bench.run import worker
    from viac_bench.run.plan import RunOptions

    monkeypatch.setattr(worker, "PROGRESS_EVERY_S", 0.3)
    budget = Budget(600, 600, 1, 1, learning_starts=100)
    [spec] = grid("test", [SLOW_PENDULUM], [agentspec.parse(SMALL_TD3)], [0], lambda t: budget)
    out = io.StringIO()
    reporter = PlainReporter([spec], interval=0.0, stream=out)
    options = RunOptions(checkpoint_dir=tmp_path, torch_threads=1)
    worker.execute_job(spec, options, lambda event: reporter.event(spec, event))
    printed = out.getvalue().splitlines()
    lines = [ln.split(f"  {spec.label}: ", 1)[1] for ln in printed if f"  {spec.label}: " in ln]
    shown = [int(ln.split("/", 1)[0]) for ln in lines]
    between = [s for s in shown if 0 < s < 600]
    assert len(set(between)) >= 2 and between == sorted(between), printed  # several, each further on
    assert all("no eval yet" in ln for ln, s in zip(lines, shown, strict=True) if s < 600), printed
    totals = [float(ln.split("runs done, ", 1)[1].split("%", 1)[0]) for ln in printed if "runs done, " in ln]
    # each block's total is its one run's line (the same share of the same budget), to the printed digit;
    # the last block follows the run's end, and has no line
    assert [f"{p:.1f}" for p in totals[:-1]] == [f"{100 * s / 600:.1f}" for s in shown], printed
    assert totals[-1] == 100.0 and "completed " in printed[-2], printed


def test_only_a_run_past_its_first_checkpoint_with_none_in_the_folder_is_unresumable(tmp_path: Path) -> None:
    """`campaign.unresumable`'s boundary: a run whose records reach its first checkpoint step but not past it
    may have been killed before that checkpoint was written (its records go first), so it restarts from step
    0 unasked; past it, a checkpoint was written, so its absence is refused; a completed run with a gap is
    redone by design, and a run whose checkpoint is in the folder resumes."""
    from viac_bench.cli.main import build_parser
    from viac_bench.cli.run import resolve_args
    from viac_bench.results.store import Store
    from viac_bench.run import campaign
    from viac_bench.run.plan import checkpoint_path

    argv = ["run", "--suite", "classic", "--tasks", "Pendulum", "--agents", "td3", "--seeds", "4"]
    argv += ["--steps", "2000", "--eval-every", "200", "--learning-starts", "1000", "--vectorize-seeds", "1"]
    argv += ["--store", str(tmp_path / "r.db")]
    request, _ = resolve_args(build_parser().parse_args(argv))
    plan = build_plan(request)
    execution = campaign.check(request, plan)
    specs = plan.grid()
    at_first, past, completed, resumable = specs  # 10 evaluations: a checkpoint at every one, from 200
    with Store(tmp_path / "r.db") as store:
        for s, step in zip(specs, (200, 400, 400, 400), strict=True):
            declare_run(store, s.key, seed=s.seed)  # what `unresumable` reads: its status and progress
            store.mark_running(s.key)
            store.set_progress(s.key, step, 1.0)
        store.finish_run(completed.key, "completed")  # but its evaluations are missing: redone
        execution.checkpoint_dir.mkdir(parents=True)
        checkpoint_path(execution.checkpoint_dir, resumable.key).write_bytes(b"")
        found = campaign.Found(store, specs, {}, set(), specs)
        lost = campaign.unresumable(request, execution, found)
        assert [(u.spec.key, u.stored_step) for u in lost] == [(past.key, 400)]
        assert campaign.unresumable_text(lost, execution.checkpoint_dir).startswith(
            f"{past.label} has records stored up to step 400, but {execution.checkpoint_dir} holds no "
        )
        forced = dataclasses.replace(request, force=True)
        assert campaign.unresumable(forced, execution, found) == []  # --force restarts every run anyway
