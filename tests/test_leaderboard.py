"""The leaderboard end to end on stores filled through the real Store API with hand-made runs.

The classic store (answers worked out by hand below):

    agent          Pendulum finals (seeds 0, 1, 2)   MountainCarContinuous finals   Q-bias P / MC   wall s/1k
    td3            -1000, -900, -800  (mean -900)    50, 60, 70 (mean 60)           10 / 1          2
    td3+bon:n=64    -400, -300, -200  (mean -300)    52, 58, 71 (mean 60.33)         5 / 3          8
    td3+bon:n=4     -500, -500, -500                 60, 60, 60                      8 / 1          4
    td3+expectile   -600, -500 (seeds 0, 1 only)     (none: a ragged grid)           9 / -          3

Each run is evaluated at steps 1000 and 2000; the step-1000 score is the final one minus 100. A failed run of
td3 seed 3 is stored too and must not count.
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path

import numpy as np
import pytest
import scipy.stats
from conftest import cli

from viac_bench.contracts.errors import UsageError
from viac_bench.core import registry
from viac_bench.report import build_tables, load, metadata, render
from viac_bench.report.confirmatory import with_analysis
from viac_bench.report.data import plain_agent, split_spec
from viac_bench.report.plots import make_plots
from viac_bench.report.render import html_escape, md_escape
from viac_bench.report.tables import TOO_FEW_SEEDS, Cell, Table, sweep_groups
from viac_bench.results import stats
from viac_bench.results.store import Store
from viac_bench.run.experiment import Analysis
from viac_bench.run.provenance import provenance

P, MC = "classic/Pendulum-v1", "classic/MountainCarContinuous-v1"
FINALS = {
    ("td3", P): [-1000.0, -900.0, -800.0],
    ("td3", MC): [50.0, 60.0, 70.0],
    ("td3+bon:n=64", P): [-400.0, -300.0, -200.0],
    ("td3+bon:n=64", MC): [52.0, 58.0, 71.0],
    ("td3+bon:n=4", P): [-500.0, -500.0, -500.0],
    ("td3+bon:n=4", MC): [60.0, 60.0, 60.0],
    ("td3+expectile", P): [-600.0, -500.0],
}
BIAS = {("td3", P): 10.0, ("td3", MC): 1.0, ("td3+bon:n=64", P): 5.0, ("td3+bon:n=64", MC): 3.0}
BIAS |= {("td3+bon:n=4", P): 8.0, ("td3+bon:n=4", MC): 1.0, ("td3+expectile", P): 9.0}
WALL_PER_1K = {"td3": 2.0, "td3+bon:n=64": 8.0, "td3+bon:n=4": 4.0, "td3+expectile": 3.0}
BUDGET = {"steps": 2000, "eval_every": 1000, "eval_episodes": 2}


def evaluate_all(store: Store, key: str, returns: list[float], lengths: list[int]) -> None:
    """Every evaluation `BUDGET` defines, each with these episodes: a run counts as completed only when the
    store holds all of them."""
    for step in range(BUDGET["eval_every"], BUDGET["steps"] + 1, BUDGET["eval_every"]):
        wall = step / 1000
        store.add_evaluation(key, step=step, updates=step, wall_s=wall, returns=returns, lengths=lengths)


def declare(
    store: Store,
    suite: str,
    task: str,
    agent: str,
    seed: int,
    status: str = "completed",
    **recorded: object,
) -> str:
    """A run of `status`, one attempt whose provenance is this machine's, plus the `recorded` fields."""
    key = f"{suite}|{task}|{agent}|{seed}"
    store.upsert_run(
        key=key, suite=suite, task_id=task, task_version=1, agent=agent, config={}, seed=seed, budget=BUDGET
    )
    store.mark_running(key, provenance={**provenance(), **recorded})
    store.finish_run(key, status)
    return key


def fill_classic(path: Path) -> Path:
    with Store(path) as store:
        for (agent, task), finals in FINALS.items():
            for seed, final in enumerate(finals):
                key = declare(store, "classic", task, agent, seed, seeds_batched=1)
                for step, ret in ((1000, final - 100), (2000, final)):
                    store.add_evaluation(
                        key,
                        step=step,
                        updates=step,
                        wall_s=WALL_PER_1K[agent] * step / 1000,
                        returns=[ret - 1, ret + 1],  # mean ret
                        lengths=[200, 200],
                        q_bias=BIAS[agent, task],
                    )
        failed = declare(store, "classic", P, "td3", 3, status="failed")
        store.add_evaluation(failed, step=1000, updates=1000, wall_s=1, returns=[0.0], lengths=[200])
    return path


@pytest.fixture(scope="module")
def classic_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return fill_classic(tmp_path_factory.mktemp("lb") / "results.db")


def table(tables: list[Table], key: str) -> Table:
    return next(t for t in tables if t.key == key)


def record(t: Table, **match: object) -> dict:
    return next(r for r in t.records if all(r.get(k) == v for k, v in match.items()))


def test_agent_specs_and_default_baselines() -> None:
    assert split_spec("td3:lr=0.001+bon:n=16") == ("td3:lr=0.001", ["bon:n=16"])
    assert plain_agent("td3+bon:n=64") == "td3" and plain_agent("td3:lr=0.001+bon:n=16") == "td3:lr=0.001"
    assert plain_agent("sac") is None
    groups = sweep_groups(["td3", "td3+bon:n=64", "td3+bon:n=4", "td3+expectile", "sac+bon:n=2"])
    assert groups == [("td3", "bon", "n", [("4", "td3+bon:n=4"), ("64", "td3+bon:n=64")])]


def test_final_performance_marks_best_and_bolds_significant_cells(classic_store: Path) -> None:
    board = load(classic_store)
    assert board.excluded == {"failed": 1}
    t = table(build_tables(board), "final")
    # Pendulum: bon -300 vs td3 -900, SD 100 each, n 3: t = 600 / sqrt(2 * 100^2 / 3) = 7.35, p ~ 0.002 < 0.05
    bon_p = record(t, agent="td3+bon:n=64", task=P)
    assert bon_p["mean"] == -300.0 and bon_p["significant"] and bon_p["best"] and bon_p["p_value"] < 0.01
    # MountainCar: 60.33 vs 60 with SDs near 10: far from significant; 60.33 is still the best mean
    bon_mc = record(t, agent="td3+bon:n=64", task=MC)
    assert not bon_mc["significant"] and bon_mc["best"] and bon_mc["p_value"] > 0.5
    # the baseline itself is never tested; SEM of -1000, -900, -800 is 100 / sqrt(3)
    td3 = record(t, agent="td3", task=P)
    assert (
        td3["baseline"] is None and td3["p_value"] is None and td3["sem"] == pytest.approx(100 / math.sqrt(3))
    )
    row = next(r for r in t.rows if r[0].text == "td3+bon:n=64")
    assert row[1].bold and row[1].best and not row[2].bold
    # the ragged cell shows its n; the missing one a dash
    exp = next(r for r in t.rows if r[0].text == "td3+expectile")
    assert exp[1].text == "-550.0 \u00b1 50.0 (n=2)" and exp[2].text == "\u2014"


def test_final_performance_adjusts_p_over_the_tables_family_of_tests(classic_store: Path) -> None:
    """The family is every (agent vs baseline) x task test the table makes: 3 agents with td3 as baseline x
    2 tasks, less td3+expectile on MountainCar (no runs), is 5 tests."""
    final = lambda **kw: table(build_tables(load(classic_store, **kw)), "final")  # noqa: E731
    holm, bh, raw = final(), final(correction="bh"), final(correction="none")
    assert "Holm-adjusted" in holm.caption and "over the 5 tests of this table" in holm.caption
    tested = [r for r in holm.records if r["p_value"] is not None]
    assert len(tested) == 5 and all(r["correction"] == "holm" and r["alpha"] == 0.05 for r in tested)
    # Holm: the k-th smallest raw p of 5 times (5 - k + 1), kept monotone
    ps = sorted(r["p_value"] for r in tested)
    want = np.maximum.accumulate([min(1.0, (5 - k) * p) for k, p in enumerate(ps)])
    assert sorted(r["p_adjusted"] for r in tested) == pytest.approx(list(want))
    for r in tested:
        assert r["significant"] == (r["p_adjusted"] < 0.05)
    # td3+bon:n=4 on Pendulum (-500 x 3 vs -900 +- 100): raw p ~ 0.02 is bold uncorrected, not after Holm
    cell = dict(agent="td3+bon:n=4", task=P)
    assert 0.01 < record(raw, **cell)["p_value"] < 0.05 and record(raw, **cell)["significant"]
    assert not record(holm, **cell)["significant"] and record(holm, **cell)["p_adjusted"] > 0.05
    assert record(raw, **cell)["p_adjusted"] == record(raw, **cell)["p_value"]
    assert "uncorrected" in raw.caption and "Benjamini-Hochberg" in bh.caption
    # BH is never stricter than Holm; an untested cell has no p of either kind
    assert all(record(bh, agent=r["agent"], task=r["task"])["p_adjusted"] <= r["p_adjusted"] for r in tested)
    td3 = record(holm, agent="td3", task=P)
    assert td3["p_value"] is None and td3["p_adjusted"] is None and not td3["significant"]
    # a smaller alpha unbolds the cell bold at 0.05 (adjusted p ~ 0.01)
    strict = record(final(alpha=0.001), agent="td3+bon:n=64", task=P)
    assert not strict["significant"] and "p < 0.001" in final(alpha=0.001).caption


def test_a_bold_cell_shows_its_adjusted_p_in_markdown_and_html(classic_store: Path) -> None:
    board = load(classic_store)
    tables, meta = build_tables(board), metadata(board)
    p_adj = record(table(tables, "final"), agent="td3+bon:n=64", task=P)["p_adjusted"]
    shown = f"{p_adj:.3f}"
    md = render("markdown", tables, meta, [])
    row = next(line for line in md.splitlines() if line.startswith("| td3+bon:n=64 | **"))
    assert f"\u2605 (p\\_adj {shown})" in row
    assert f"<b>-300.0 \u00b1 57.7</b> \u2605 (p_adj {shown})" in render("html", tables, meta, [])
    # the CSV carries raw and adjusted p side by side; the provenance names the correction
    rows = list(csv.DictReader(io.StringIO(render("csv", tables, meta, []))))
    cell = next(r for r in rows if r["table"] == "final" and r["agent"] == "td3+bon:n=64" and r["task"] == P)
    assert float(cell["p_adjusted"]) == pytest.approx(p_adj) and float(cell["p_value"]) < p_adj
    assert "Holm" in meta["significance"]


@pytest.mark.parametrize(
    ("flag", "value", "message"),
    [
        ("--alpha", "1.5", "'1.5' is not a significance level: give a number in (0, 1)"),
        ("--alpha", "0", "'0' is not a significance level"),
        ("--alpha", "nan", "'nan' is not a significance level"),
        ("--alpha", "five", "'five' is not a significance level"),
        ("--correction", "sidak", "invalid choice: 'sidak'"),
    ],
)
def test_bad_alpha_or_correction_is_one_line_exit_2(
    flag: str, value: str, message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    from viac_bench.cli.main import main

    with pytest.raises(SystemExit) as exc:
        main(["leaderboard", flag, value])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and message in err and err.count("\n") == 1, err


def test_the_clis_defaults_are_the_statistics_defaults() -> None:
    from viac_bench.cli import leaderboard as cli_leaderboard
    from viac_bench.results import stats

    assert cli_leaderboard.ALPHA == stats.ALPHA and cli_leaderboard.CORRECTION == stats.CORRECTION
    assert cli_leaderboard.CORRECTIONS == stats.CORRECTIONS
    with pytest.raises(UsageError, match="strictly between 0 and 1"):
        load("unused.db", alpha=1.0)
    with pytest.raises(UsageError, match="--correction 'x' is unknown"):
        load("unused.db", correction="x")


def test_paper_normalization_by_hand_and_the_ragged_agent_is_flagged(classic_store: Path) -> None:
    t = table(build_tables(load(classic_store, normalize="paper")), "normalized")
    # Pendulum min -1000, max -200 (range 800); MountainCar min 50, max 71 (range 21).
    # td3 per seed: (0 + 0)/2, (0.125 + 10/21)/2, (0.25 + 20/21)/2 -> mean (0.125 + 10/21) / 2
    td3 = record(t, agent="td3")
    assert td3["mean"] == pytest.approx((0.125 + 10 / 21) / 2) and td3["n"] == 3 and td3["flag"] == ""
    # bon:n=64: Pendulum 0.75, 0.875, 1 (mean 0.875); MountainCar 2/21, 8/21, 21/21 (mean 31/63)
    assert record(t, agent="td3+bon:n=64")["mean"] == pytest.approx((0.875 + 31 / 63) / 2)
    # expectile ran Pendulum only: its mean is over that task (0.5, 0.625) and it is flagged
    exp = record(t, agent="td3+expectile")
    assert exp["mean"] == pytest.approx(0.5625) and exp["tasks"] == 1 and MC in exp["flag"]
    assert [r["agent"] for r in t.records][0] == "td3+bon:n=64"  # sorted best first


def test_reference_normalization_and_last_k(classic_store: Path) -> None:
    # Pendulum reference: low -1233.66, high 0; MountainCar: low -33.25, high 90.
    ref = lambda x, lo, hi: (x - lo) / (hi - lo)  # noqa: E731
    t = table(build_tables(load(classic_store)), "normalized")
    want = (ref(-900, -1233.66, 0) + ref(60, -33.25, 90)) / 2  # 0.2705 and 0.7566 -> 0.5135
    assert record(t, agent="td3")["mean"] == pytest.approx(want)
    # last 2 evaluations: each seed's mean of (final - 100, final) = final - 50
    two = build_tables(load(classic_store, last_k=2))
    assert record(table(two, "final"), agent="td3", task=P)["mean"] == pytest.approx(-950.0)
    assert "the mean of the last 2 evaluations of each seed" in table(two, "final").caption
    assert (
        "Final: each seed's success rate averaged over its last 2 evaluations."
        in table(two, "success").caption
    )


def test_aggregates_bias_compute_and_sweeps(classic_store: Path) -> None:
    tables = build_tables(load(classic_store, normalize="paper"))
    agg = record(table(tables, "aggregates"), agent="td3+bon:n=64")
    if agg["iqm_interval"] == "too few seeds":  # 3 seeds x 2 tasks: as the measured coverage decides
        assert agg["iqm_low"] is None and agg["iqm"] is not None
    else:
        assert agg["iqm_low"] <= agg["iqm"] <= agg["iqm_high"]
    # P(bon > td3): Pendulum all 9 pairs won: 1; MountainCar: 52>50; 58>50; 71>50,60,70: 5/9; (1 + 5/9)/2
    assert agg["p_improvement"] == pytest.approx((1 + 5 / 9) / 2) and agg["baseline"] == "td3"
    gain = table(tables, "gain_vs_bias")
    # Pendulum: bon:n=64 gains 0.875 - 0.125 = 0.75 with bias 5 - 10 = -5: the best without a bias increase
    assert record(gain, agent="td3+bon:n=64", task=P)["best_without_bias_increase"]
    assert record(gain, agent="td3+bon:n=64", task=MC)["bias_increased"] is True
    cost = record(table(tables, "compute"), agent="td3+bon:n=64")
    assert cost["updates_per_1k"] == pytest.approx(1000) and cost["wall_s_rel"] == pytest.approx(4.0)
    sweep = table(tables, "sweeps")
    assert [r["value"] for r in sweep.records] == ["4", "64"]
    assert table(tables, "success").notes == ["No task in this selection defines success."]


def test_the_compute_table_names_how_many_seeds_shared_each_runs_process(tmp_path: Path) -> None:
    """A batched run's wall time is its process's, spent on every seed of it: table 6 says how many."""
    with Store(tmp_path / "s.db") as store:
        for seed, n in enumerate([2, 2, 1]):  # seeds 0 and 1 batched together, seed 2 alone
            evaluate_all(store, declare(store, "classic", P, "td3", seed, seeds_batched=n), [-9.0], [200])
        for seed in range(3):  # stored before the runner recorded it
            evaluate_all(store, declare(store, "classic", P, "sac", seed), [-9.0], [200])
    cost = table(build_tables(load(tmp_path / "s.db")), "compute")
    assert record(cost, agent="td3")["seeds_per_process"] == "1, 2"
    assert record(cost, agent="sac")["seeds_per_process"] == "?"
    column = cost.columns.index("seeds / process")
    assert {r[0].text: r[column].text for r in cost.rows} == {"td3": "1, 2", "sac": "?"}


def test_the_compute_table_compares_wall_time_only_like_with_like(tmp_path: Path) -> None:
    """Relative wall time: per task, only runs of one CPU model and one number of seeds per process that
    agent and baseline share; a task without such runs is left out and named, an agent with none reads
    'not comparable' with why. Relative updates do not depend on the host and count every task."""

    def run(store: Store, task: str, agent: str, seed: int, wall_per_1k: float, *attempts: tuple) -> None:
        (cpu, batched), *more = attempts  # each attempt's host model and seeds per process
        key = declare(store, "classic", task, agent, seed, cpu=cpu, seeds_batched=batched)
        for cpu, batched in more:
            store.mark_running(key, provenance={"cpu": cpu, "seeds_batched": batched})
        store.finish_run(key, "completed")
        for step in (1000, 2000):
            w = wall_per_1k * step / 1000
            store.add_evaluation(key, step=step, updates=step, wall_s=w, returns=[-9.0], lengths=[200])

    with Store(tmp_path / "s.db") as store:
        for seed in range(2):
            run(store, P, "td3", seed, 2.0, ("CPU A", 1))
            run(store, P, "td3+expectile", seed, 6.0, ("CPU A", 1))  # 3x, like with like
            run(store, MC, "td3", seed, 2.0, ("CPU A", 5))
            run(store, MC, "td3+expectile", seed, 1.0, ("CPU B", 5))  # another host: left out
            run(store, P, "td3+bon:n=4", seed, 8.0, ("CPU A", 1), ("CPU B", 1))  # resumed elsewhere
            for task in (P, MC):
                run(store, task, "sac", seed, 2.0, ("CPU A", 1))
                run(store, task, "sac+expectile", seed, 3.0, ("CPU A", 5))
            run(store, P, "sac+bon:n=4", seed, 3.0, ("CPU A", None))  # stored before it was recorded
    cost = table(build_tables(load(tmp_path / "s.db")), "compute")
    column = cost.columns.index("wall (rel.)")
    cells = {r[0].text: r[column].text for r in cost.rows}
    assert cells["td3+expectile"] == "3.00\u00d7 (1 of 2 tasks; others: hosts differ)"
    assert cells["td3+bon:n=4"] == "not comparable: hosts differ"
    assert cells["sac+expectile"] == "not comparable: seeds per process differ"
    assert cells["sac+bon:n=4"] == "not comparable: seeds per process not recorded"
    assert cells["td3"] == cells["sac"] == "\u2014"  # baselines themselves
    exp = record(cost, agent="td3+expectile")
    assert exp["wall_s_rel"] == pytest.approx(3.0) and (
        exp["wall_s_rel_tasks"],
        exp["wall_s_rel_of_tasks"],
    ) == (
        1,
        2,
    )
    assert record(cost, agent="sac+expectile")["wall_s_rel"] is None
    assert record(cost, agent="sac+expectile")["updates_rel"] == pytest.approx(1.0)  # every task counts


def test_success_rate_and_area_under_the_success_curve(tmp_path: Path) -> None:
    task = "robotics/FetchReach-v1"
    with Store(tmp_path / "s.db") as store:
        for seed in (0, 1):
            key = declare(store, "sparse", task, "td3", seed)
            # success rate 0 at step 1000, 0.5 at 2000: final 0.5; area (0 + 0.5) / 2 * 1000 / 1000 = 0.25
            for step, succ in ((1000, [False, False]), (2000, [True, False])):
                store.add_evaluation(
                    key,
                    step=step,
                    updates=step,
                    wall_s=1.0,
                    returns=[-50.0, -50.0],
                    lengths=[50, 50],
                    successes=succ,
                )
    tables = build_tables(load(tmp_path / "s.db"))
    s = record(table(tables, "success"), agent="td3")
    assert s["final"] == pytest.approx(0.5) and s["auc"] == pytest.approx(0.25)
    # a success-metric task is scored by its success rate, not its return
    assert record(table(tables, "final"), agent="td3")["mean"] == pytest.approx(0.5)


def test_escaping_in_markdown_and_html() -> None:
    nasty = "a|b<script>`x`\nnext*_"
    assert md_escape(nasty) == "a\\|b\\<script\\>\\`x\\` next\\*\\_"
    assert html_escape(nasty) == "a|b&lt;script&gt;`x` next*_"
    t = Table("final", "2. T", "cap", ["agent", "x"], rows=[[Cell(nasty), Cell("1", bold=True, best=True)]])
    meta = {"suite": "s<1>", "store": "p|q"}
    md = render("markdown", [t], meta, [])
    row = next(line for line in md.splitlines() if line.startswith("| a\\|"))
    assert row.count("|") - row.count("\\|") == 3 and "**1** \u2605" in row and "<script>" not in md
    page = render("html", [t], meta, [])
    assert "&lt;script&gt;" in page and "<b>1</b>" in page
    assert page.count("<script>") == 1 and page.index("<script>") > page.index("&lt;script&gt;")  # ours, last


def test_every_table_lists_the_agents_in_table_1s_order(classic_store: Path) -> None:
    """One order across tables: best normalized score first (table 1's ranking)."""
    board = load(classic_store)
    tables = build_tables(board)
    scores = {r["agent"]: r["mean"] for r in table(tables, "normalized").records}
    ranked = sorted(scores, key=lambda a: -scores[a])
    assert board.agents == ranked and ranked[0] == "td3+bon:n=64"  # the hand-made board's best
    for key in ("normalized", "final", "aggregates", "bias", "compute"):
        rows = [r[0].text for r in table(tables, key).rows]
        assert rows == [a for a in ranked if a in rows], key


def test_exports_parse_back_and_name_their_provenance(classic_store: Path) -> None:
    board = load(classic_store)
    tables, meta = build_tables(board), metadata(board)
    assert meta["seeds"] == [0, 1, 2] and meta["budgets"] == [BUDGET] and "numpy" in meta["packages"]
    doc = json.loads(render("json", tables, meta, []))
    assert doc["meta"]["store"] == str(classic_store) and doc["meta"]["runs_counted"] == "completed runs only"
    keys = [t["key"] for t in doc["tables"]]
    assert keys == [
        "normalized",
        "final",
        "aggregates",
        "success",
        "success_curve",
        "bias",
        "gain_vs_bias",
        "compute",
        "sweeps",
    ]
    rows = list(csv.DictReader(io.StringIO(render("csv", tables, meta, []))))
    assert {r["table"] for r in rows} >= {"meta", "final", "normalized"}
    final = [r for r in rows if r["table"] == "final" and r["agent"] == "td3" and r["task"] == P]
    assert float(final[0]["mean"]) == -900.0
    assert any(
        r["field"] == "store" and r["value"] == str(classic_store) for r in rows if r["table"] == "meta"
    )


def test_exports_name_every_attempts_commit_and_host(tmp_path: Path) -> None:
    """A run resumed on another machine from a checkout with local changes: the export names both
    attempts' commits (the dirty one with its diff's hash) and both hosts by their host ids."""
    with Store(tmp_path / "s.db") as store:
        key = declare(
            store, "classic", P, "td3", 0, git_commit="aaa", git_dirty_diff_sha256=None, host_id="CPU A #1"
        )
        store.mark_running(
            key,
            provenance={"git_commit": "bbb+dirty", "git_dirty_diff_sha256": "f" * 64, "host_id": "CPU B #2"},
        )
        store.finish_run(key, "completed")
        evaluate_all(store, key, [-9.0], [200])
    meta = metadata(load(tmp_path / "s.db"))
    assert meta["git_commits"] == ["aaa", "bbb+dirty (diff ffffffffffff)"]
    assert meta["hosts"] == ["CPU A #1", "CPU B #2"]
    assert meta["attempts"] == "2 attempts recorded over 1 runs"


PLOTS = ["learning_curves", "aggregate_curve", "performance_profiles", "probability_of_improvement"]


def test_plots_are_valid_pngs_linked_by_markdown_and_embedded_by_html(
    classic_store: Path, tmp_path: Path
) -> None:
    board = load(classic_store)
    plots = make_plots(board, tmp_path / "plots")
    names = [p[0] for p in plots]
    assert names == PLOTS
    for _, _, png, path in plots:
        assert path is not None and path.read_bytes() == png and png.startswith(b"\x89PNG\r\n\x1a\n")
    tables, meta = build_tables(board), metadata(board)
    md = render("markdown", tables, meta, plots, link_base=tmp_path)
    assert "](plots/learning_curves.png)" in md
    page = render("html", tables, meta, plots)
    assert page.count("data:image/png;base64,") == 4


def test_an_agent_keeps_its_color_in_every_panel_and_plot(tmp_path: Path) -> None:
    """A panel without the first agent's runs does not shift the others' colors away from the legend, which
    names every agent with a curve though the first panel lacks one."""
    from viac_bench.report.plots import agent_styles, aggregate_curve, learning_curves, performance_profiles

    with Store(tmp_path / "s.db") as store:
        for agent, task in (("sac", MC), ("td3", P), ("td3", MC), ("td3+expectile", P)):
            for seed in (0, 1):
                evaluate_all(store, declare(store, "classic", task, agent, seed), [-100.0 - seed], [200])
    board = load(tmp_path / "s.db")
    on = {P: ["td3", "td3+expectile"], MC: ["sac", "td3"]}
    assert board.tasks == [P, MC] and sorted(board.agents) == ["sac", "td3", "td3+expectile"]
    # a panel lacks an agent ranked before one it has: there the color cycle alone would shift the colors
    rank = board.agents.index
    assert any(rank(a) < rank(b) for have in on.values() for a in board.agents if a not in have for b in have)
    styles = agent_styles(board.agents)
    assert (
        len({(s["color"], s["linestyle"]) for s in agent_styles([f"a{i}" for i in range(40)]).values()}) == 40
    )

    def colors(ax) -> dict[str, str]:
        return {ln.get_label(): ln.get_color() for ln in ax.get_lines() if not ln.get_label().startswith("_")}

    curves = learning_curves(board)
    pendulum, mountaincar = curves.axes[:2]
    assert colors(pendulum) == {a: styles[a]["color"] for a in on[P]}
    assert colors(mountaincar) == {a: styles[a]["color"] for a in on[MC]}
    assert [t.get_text() for t in pendulum.get_legend().get_texts()] == board.agents
    for fig in (aggregate_curve(board), performance_profiles(board)):
        (ax,) = fig.axes
        assert {label.split(" ")[0]: c for label, c in colors(ax).items()} == {
            a: s["color"] for a, s in styles.items()
        }


def test_the_improvement_bars_draw_a_whisker_only_where_table_3_has_an_interval(tmp_path: Path) -> None:
    from viac_bench.report.plots import improvement_bars

    tasks = (P, MC, "classic/InvertedPendulum-v1")
    for seeds in (2, 10):  # too few seeds for an interval at 2 x 3 tasks; enough at 10 (coverage.md)
        with Store(tmp_path / f"{seeds}.db") as store:
            for agent in ("td3", "td3+expectile"):
                for task in tasks:
                    for seed in range(seeds):
                        key = declare(store, "classic", task, agent, seed)
                        evaluate_all(store, key, [-100.0 * (seed + 1) - len(agent)], [200])
        board = load(tmp_path / f"{seeds}.db")
        estimate = stats.probability_of_improvement(
            board.normalized_finals("td3+expectile"), board.normalized_finals("td3")
        )
        has = bool(np.isfinite(estimate.low))
        assert has == stats.interval_supported("poi", seeds, len(tasks)) == (seeds == 10)
        fig = improvement_bars(board)
        assert fig is not None
        (ax,) = fig.axes
        (label,) = [t.get_text() for t in ax.get_yticklabels()]
        assert label.startswith("P(td3+expectile > td3)") and ("no interval" in label) == (not has)
        assert bool(ax.collections) == has  # the whiskers: a LineCollection, drawn only with an interval


@pytest.mark.slow
def test_cli_end_to_end(classic_store: Path, tmp_path: Path) -> None:
    out = tmp_path / "out" / "board.md"
    proc = cli(
        "leaderboard", "--store", str(classic_store), "--out", str(out), "--plots", str(tmp_path / "p")
    )
    assert proc.returncode == 0, proc.stderr
    text = out.read_text()
    for title in (
        "1. Normalized",
        "2. Final performance",
        "3. Robust",
        "4. Success",
        "5. Over",
        "6. Compute",
    ):
        assert f"## {title}" in text
    assert (tmp_path / "p" / "learning_curves.png").exists() and "](../p/learning_curves.png)" in text
    page = cli("leaderboard", "--store", str(classic_store), "--format", "html", "--normalize", "paper")
    assert page.returncode == 0 and "<section id='aggregates'>" in page.stdout
    as_json = cli(
        "leaderboard", "--store", str(classic_store), "--format", "json", "--baseline", "td3+bon:n=4"
    )
    doc = json.loads(as_json.stdout)
    final = next(t for t in doc["tables"] if t["key"] == "final")
    assert {r["baseline"] for r in final["records"] if r["agent"] != "td3+bon:n=4"} == {"td3+bon:n=4"}


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--store", "{tmp}/nope.db"], "no store at"),
        (["--store", "{empty}"], "holds no runs"),
        (["--store", "{store}", "--suite", "dmc"], "no runs of suite 'dmc'"),
        (["--store", "{store}", "--baseline", "sac"], "baseline 'sac' has no runs"),
        (["--store", "{store}", "--last-k", "0"], "--last-k must be >= 1"),
        (["--store", "{store}", "--format", "csv", "--out", "{tmp}/b.json"], "is named as a json file"),
    ],
)
def test_cli_errors_are_one_line_exit_2(
    classic_store: Path, tmp_path: Path, args: list[str], message: str
) -> None:
    empty = tmp_path / "empty.db"
    Store(empty).close()
    filled = [a.format(tmp=tmp_path, empty=empty, store=classic_store) for a in args]
    proc = cli("leaderboard", *filled)
    assert proc.returncode == 2 and message in proc.stderr and proc.stderr.count("\n") == 1, proc.stderr


def test_the_export_format_is_the_one_outs_name_says(
    classic_store: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Without --format, --out's suffix picks the export (an unknown one: Markdown); a --format that the
    suffix contradicts writes nothing."""
    from viac_bench.cli.main import main

    def export(name: str, *flags: str) -> str:
        assert (
            main(["leaderboard", "--store", str(classic_store), "--out", str(tmp_path / name), *flags]) == 0
        )
        return (tmp_path / name).read_text()

    assert json.loads(export("b.json"))["tables"][0]["key"] == "normalized"
    assert export("b.CSV").startswith("table,") and "<section id='final'>" in export("b.htm")
    assert export("b.txt").startswith("# Leaderboard") and export("b.md") == export("b.txt")
    assert export("board.json", "--format", "json") == export("b.json")
    assert (
        main(
            [
                "leaderboard",
                "--store",
                str(classic_store),
                "--format",
                "html",
                "--out",
                str(tmp_path / "x.csv"),
            ]
        )
        == 2
    )
    assert "--format html but --out" in capsys.readouterr().err and not (tmp_path / "x.csv").exists()


def test_out_dir_writes_every_export_as_the_single_exports_would(
    classic_store: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from viac_bench.cli.main import main

    assert main(["leaderboard", "--store", str(classic_store), "--out-dir", str(tmp_path / "board")]) == 0
    board = tmp_path / "board"
    names = {"leaderboard.md", "leaderboard.html", "leaderboard.csv", "leaderboard.json", "plots"}
    assert {p.name for p in board.iterdir()} == names
    assert {p.name for p in (board / "plots").iterdir()} == {f"{n}.png" for n in PLOTS}
    one = tmp_path / "one"
    for fmt, name in (("markdown", "md"), ("html", "html"), ("csv", "csv"), ("json", "json")):
        args = ["--format", fmt, "--out", str(one / f"leaderboard.{name}"), "--plots", str(one / "plots")]
        assert main(["leaderboard", "--store", str(classic_store), *args]) == 0
        assert (board / f"leaderboard.{name}").read_text() == (one / f"leaderboard.{name}").read_text(), fmt
    assert "](plots/learning_curves.png)" in (board / "leaderboard.md").read_text()
    for flags, named in ((["--out", "x.md"], "--out"), (["--format", "csv"], "--format")):
        assert (
            main(["leaderboard", "--store", str(classic_store), "--out-dir", str(tmp_path / "n"), *flags])
            == 2
        )
        err = capsys.readouterr().err
        assert f"--out-dir writes every format, each to its own file; give it without {named}" in err
    assert not (tmp_path / "n").exists()
    assert main(["leaderboard", "--store", str(classic_store), "--out-dir", str(classic_store)]) == 2
    assert f"--out-dir {str(classic_store)!r} is a file; give a folder" in capsys.readouterr().err


def test_her_rows_success_levels_and_success_curves(tmp_path: Path) -> None:
    task = "robotics/FetchReach-v1"
    # success rates by step 1000, 2000, 3000 (10 episodes each):
    curves = {
        ("td3", None, 0): [0.0, 0.0, 0.1],
        ("td3", None, 1): [0.0, 0.1, 0.0],
        ("td3", "future", 0): [0.2, 0.6, 0.9],  # 50% at 2000, 90% at 3000
        ("td3", "future", 1): [0.5, 0.9, 1.0],  # 50% at 1000, 90% at 2000
        ("td3", "future", 2): [0.1, 0.3, 0.4],  # neither
        ("td3+expectile", "future", 0): [0.9, 1.0, 1.0],
        ("td3+expectile", "final:k=2", 0): [0.0, 0.5, 0.5],
    }
    with Store(tmp_path / "s.db") as store:
        for (agent, her_spec, seed), rates in curves.items():
            key = f"{agent}|{her_spec}|{seed}"
            store.upsert_run(
                key=key,
                suite="sparse",
                task_id=task,
                task_version=1,
                agent=agent,
                config={} if her_spec is None else {"her": her_spec},
                seed=seed,
                budget=BUDGET,
            )
            store.mark_running(key)
            store.finish_run(key, "completed")
            for i, rate in enumerate(rates):
                wins = round(rate * 10)
                store.add_evaluation(
                    key,
                    step=1000 * (i + 1),
                    updates=0,
                    wall_s=1.0,
                    returns=[-1.0] * 10,
                    lengths=[50] * 10,
                    successes=[True] * wins + [False] * (10 - wins),
                )
    board = load(tmp_path / "s.db")
    assert sorted(board.agents) == ["td3", "td3+expectile/her", "td3+expectile/her:final:k=2", "td3/her"]
    assert board.baselines["td3+expectile/her"] == "td3/her"  # HER compares with HER
    assert board.baselines["td3+expectile/her:final:k=2"] is None  # no td3/her:final:k=2 in the store
    assert split_spec("td3+bon:n=16/her") == ("td3/her", ["bon:n=16"])
    assert plain_agent("td3+expectile/her") == "td3/her" and plain_agent("td3/her") is None
    tables = build_tables(board)
    s = record(table(tables, "success"), agent="td3/her")
    # finals 0.9, 1.0, 0.4; 50%: 2000, 1000 and never: mean 1500; 90%: 3000, 2000, never: mean 2500
    assert s["final"] == pytest.approx(2.3 / 3)
    assert (s["steps_to_50"], s["steps_to_50_reached"], s["steps_to_50_runs"]) == (1500.0, 2, 3)
    assert (s["steps_to_90"], s["steps_to_90_reached"]) == (2500.0, 2)
    row = next(r for r in table(tables, "success").rows if r[1].text == "td3/her")
    assert (
        row[4].text == "1,500 \u00b1 500; not reached in 1/3"
        and row[5].text == "2,500 \u00b1 500; not reached in 1/3"
    )
    plain = next(r for r in table(tables, "success").rows if r[1].text == "td3")
    assert plain[4].text == "not reached (0/2)"
    curve = table(tables, "success_curve")
    at = record(curve, agent="td3/her", step=2000)
    assert at["mean"] == pytest.approx(0.6) and at["n"] == 3  # (0.6 + 0.9 + 0.3) / 3
    shown = next(r for r in curve.rows if r[1].text == "td3+expectile/her")
    assert shown[3].text == "1,000: 0.90; 2,000: 1.00; 3,000: 1.00"
    md = render("markdown", tables, metadata(board), [])
    assert "| td3+expectile/her |" in md and "\\/" not in md  # the HER marker needs no escaping


def test_two_different_runs_in_one_cell_are_refused_not_overwritten(tmp_path: Path) -> None:
    """The same row label, task and seed, but another config (here an agent whose plugin is not installed,
    so its stored name cannot be re-derived from its config): one table cell cannot hold both, so the
    leaderboard names them instead of picking one."""
    with Store(tmp_path / "s.db") as store:
        for key, config in (
            ("old", {"operator_config": {"n": 16}}),
            ("new", {"operator_config": {"n": 16, "rank": "bf16"}}),
        ):
            store.upsert_run(
                key=key,
                suite="classic",
                task_id=P,
                task_version=1,
                agent="gone+bon:n=16",
                config=config,
                seed=0,
                budget=BUDGET,
            )
            store.mark_running(key)
            store.finish_run(key, "completed")
            evaluate_all(store, key, [-100.0], [200])
    with pytest.raises(
        UsageError, match="runs old and new are both gone\\+bon:n=16 on .* seed 0 but differ in config"
    ):
        load(tmp_path / "s.db")


def test_bon_runs_stored_under_the_old_bf16_default_read_as_their_meaning_once_moved(tmp_path: Path) -> None:
    """bon's default ranking went from bf16 to fp32. A run stored before (canonical name `td3+bon`, config
    `rank: bf16`, as that code wrote it) is not taken for a run of today's `td3+bon` (whose key differs):
    the leaderboard reads stored names as they are, so it refuses the two under one name in one line, and
    once the store holds today's identities (`agentspec.restate`, `Store.rekey`, as the published stores
    were moved) the old run reads `td3+bon:rank=bf16`, beside today's `td3+bon`."""
    from viac_bench.core import agentspec, registry
    from viac_bench.results.store import RunIdentity
    from viac_bench.run.plan import grid

    task = registry.get_task(P, "classic")
    suite = registry.get_suite("classic")
    budget = suite.presets["smoke"]
    old_identity = {**agentspec.parse("td3+bon:rank=bf16").identity(), "spec": "td3+bon"}  # as then stored
    (old,) = grid("classic", [task], [agentspec.parse("td3+bon:rank=bf16")], [0], lambda t: budget)
    (new,) = grid("classic", [task], [agentspec.parse("td3+bon")], [0], lambda t: budget)
    assert new.agent == "td3+bon" and new.config["operator_config"]["rank"] == "fp32"
    assert old.key != new.key
    with Store(tmp_path / "s.db") as store:
        for key, config, final in ((old.key, old_identity, -300.0), (new.key, new.config, -200.0)):
            store.upsert_run(
                key=key,
                suite="classic",
                task_id=P,
                task_version=1,
                agent="td3+bon",  # what the old code stored for its default, and today's code for its own
                config=config,
                seed=0,
                budget=BUDGET,
            )
            store.mark_running(key)
            store.finish_run(key, "completed")
            evaluate_all(store, key, [final], [200])
    with pytest.raises(UsageError, match=rf"runs {old.key} and {new.key} are both td3\+bon on .* in config"):
        load(tmp_path / "s.db")
    with Store(tmp_path / "s.db") as store:
        stale = store.run(old.key)
        assert stale is not None
        agent, config = agentspec.restate(stale.agent, stale.config)
        assert agent == "td3+bon:rank=bf16"
        store.rekey({old.key: RunIdentity(old.key, agent, config)}, why="bon's default ranking is fp32")
    board = load(tmp_path / "s.db")
    assert sorted(r.agent for r in board.runs) == ["td3+bon", "td3+bon:rank=bf16"]
    final = table(build_tables(board), "final")
    assert record(final, agent="td3+bon:rank=bf16")["mean"] == pytest.approx(-300.0)
    assert record(final, agent="td3+bon")["mean"] == pytest.approx(-200.0)


def store_planned(path: Path, suite_name: str, task_name: str, finals: dict[str, list[float]]) -> None:
    """Completed runs as `viac-bench run` plans them (key and config by `grid`, so aliases are expanded):
    for each agent spec, one run per seed with one evaluation returning `finals[agent][seed]`."""
    from viac_bench.core import agentspec, registry
    from viac_bench.run.plan import grid

    suite = registry.get_suite(suite_name)
    task = suite.task(task_name)
    with Store(path) as store:
        for agent, scores in finals.items():
            for seed, final in enumerate(scores):
                (run,) = grid(
                    suite_name, [task], [agentspec.parse(agent)], [seed], lambda t: suite.presets["smoke"]
                )
                store.upsert_run(
                    key=run.key,
                    suite=suite_name,
                    task_id=task.id,
                    task_version=1,
                    agent=run.agent,
                    config=run.config,
                    seed=seed,
                    budget=BUDGET,
                )
                store.mark_running(run.key)
                store.finish_run(run.key, "completed")
                evaluate_all(store, run.key, [final], [1000])


def test_the_paper_codes_variant_is_marked_and_keeps_its_baseline(tmp_path: Path) -> None:
    """Runs of the paper code's best-of-64 (`vi-td3-bon`, which `dmc`'s paper preset runs) reach the board as
    `td3+bon:resample=true (paper code)`, are tested against `td3` like any bon row, and tables 1 and 2 name
    the alias; the definition's `td3+bon` is not marked."""
    finals = {
        "td3": [100.0, 110.0, 120.0],
        "vi-td3-bon": [300.0, 310.0, 320.0],
        "td3+bon": [200.0, 200.0, 210.0],
    }
    store_planned(tmp_path / "s.db", "dmc", "cheetah-run", finals)
    marked = "td3+bon:resample=true (paper code)"
    board = load(tmp_path / "s.db")
    assert sorted(board.agents) == ["td3", "td3+bon", marked]
    assert board.baselines == {"td3": None, "td3+bon": "td3", marked: "td3"}
    tables = build_tables(board)
    final = table(tables, "final")
    assert record(final, agent=marked)["mean"] == pytest.approx(310.0)
    assert record(final, agent=marked)["significant"] and record(final, agent=marked)["baseline"] == "td3"
    for key in ("final", "normalized"):
        (note,) = [n for n in table(tables, key).notes if "paper code" in n]
        assert "td3+bon:resample=true = vi-td3-bon" in note and "docs/fidelity.md" in note
    # a --baseline spec given without the note finds the marked row
    assert load(tmp_path / "s.db", baseline="td3+bon:resample=true").baselines["td3"] == marked
    assert f"| {marked} |" in render("markdown", tables, metadata(board), [])


def test_a_paper_code_row_on_a_team_task_carries_both_notes(tmp_path: Path) -> None:
    """The paper code's best-of-64 run as the centralized controller of a multi-agent task reads
    `td3+bon:resample=true (paper code) (centralized)`, and the table notes explain both marks."""
    store_planned(tmp_path / "s.db", "multiagent", "simple_spread", {"td3": [-30.0], "vi-td3-bon": [-20.0]})
    marked = "td3+bon:resample=true (paper code) (centralized)"
    board = load(tmp_path / "s.db")
    assert sorted(board.agents) == ["td3 (centralized)", marked]
    notes = table(build_tables(board), "final").notes
    (paper,) = [n for n in notes if n.startswith("(paper code)")]
    assert "td3+bon:resample=true = vi-td3-bon" in paper
    assert any(n.startswith("(centralized)") for n in notes)


def test_table_3_withholds_intervals_where_the_measured_coverage_is_too_low(
    classic_store: Path, tmp_path: Path
) -> None:
    """Each interval cell of table 3 prints "too few seeds for a 95% interval" exactly where
    `stats.interval_supported` (the measured coverage of benchmarks/results/coverage.md) says no: the classic
    store's 3 seeds x 2 tasks, and a store of 10 seeds x 3 tasks."""
    from viac_bench.report.tables import TOO_FEW_SEEDS
    from viac_bench.results import stats

    # 10 seeds x 3 tasks of two agents
    with Store(tmp_path / "s.db") as store:
        for task in (P, MC, "classic/InvertedPendulum-v1"):
            for agent, level in (("td3", 10.0), ("td3+bon", 20.0)):
                for seed in range(10):
                    final = level + 3 * seed + (seed % 3) ** 2
                    evaluate_all(store, declare(store, "classic", task, agent, seed), [final], [200])
    columns = {"iqm": "IQM", "median": "median", "mean": "mean", "optimality_gap": "optimality gap"}
    seen = set()
    for path, agent, seeds, tasks in (
        (classic_store, "td3+bon:n=64", 3, 2),
        (tmp_path / "s.db", "td3+bon", 10, 3),
    ):
        t = table(build_tables(load(path)), "aggregates")
        row, rec = next(r for r in t.rows if r[0].text == agent), record(t, agent=agent)
        for key, column in (*columns.items(), ("poi", "P(improvement)")):
            supported = stats.interval_supported(key, seeds, tasks)
            seen.add(supported)
            text = row[t.columns.index(column)].text
            field = "p_improvement" if key == "poi" else key
            assert (TOO_FEW_SEEDS in text) == (not supported), (path, key, text)
            assert (rec[f"{field}_low"] is None) == (not supported)
            assert rec[f"{field}_interval"] == (
                stats.DEFAULT_INTERVALS[key] if supported else "too few seeds"
            )
        assert "coverage" in t.caption and f"below {stats.MIN_COVERAGE:.0%}" in t.caption
    assert seen == {True, False}  # both a withheld and a printed interval were checked


# --- the confirmatory analysis: `leaderboard --config`, the [analysis] of an experiment file --------------

#: The classic store's campaign as an experiment file, with an analysis declared before its runs.
EXPERIMENT = """\
suite = "classic"
agents = ["td3", "td3+bon:n=64", "td3+expectile", "sac", "sac+expectile"]
seeds = 3
store = "results.db"

[analysis]
last-k = 2
comparisons = [["td3+bon:n=64", "td3"], ["td3+expectile", "td3"], ["sac+expectile", "sac"]]
"""


def declared(**fields: object) -> Analysis:
    """An analysis of two comparisons on the classic store, the mean of each seed's last 2 evaluations."""
    base: dict[str, object] = {
        "comparisons": (("td3+bon:n=64", "td3"), ("td3+expectile", "td3")),
        "last_k": 2,
    }
    return Analysis(**(base | fields))  # type: ignore[arg-type]


def with_declared(store: Path, analysis: Analysis, **flags: object) -> tuple[list[Table], dict]:
    """The leaderboard as `leaderboard --config experiment.toml` makes it, with these flags."""
    board = load(store, **flags)  # type: ignore[arg-type]
    return with_analysis(board, build_tables(board), metadata(board), analysis, "experiment.toml")


def last_two(agent: str, task: str) -> np.ndarray:
    """Each seed's mean of its last 2 evaluations: (final - 100 + final) / 2."""
    return np.array(FINALS[agent, task]) - 50


def test_the_confirmatory_table_recomputed_with_scipy(classic_store: Path) -> None:
    tables, _ = with_declared(classic_store, declared())
    t = tables[0]
    assert (t.key, t.title) == ("confirmatory", "Confirmatory analysis")
    raw = {}
    for agent, task in (("td3+bon:n=64", P), ("td3+bon:n=64", MC), ("td3+expectile", P)):
        a, b = last_two(agent, task), last_two("td3", task)
        rec = record(t, row="task", agent=agent, task=task)
        assert (rec["agent_mean"], rec["agent_n"], rec["baseline_n"]) == (pytest.approx(a.mean()), a.size, 3)
        assert rec["agent_sem"] == pytest.approx(scipy.stats.sem(a))
        assert rec["baseline_mean"] == pytest.approx(b.mean()) and rec["baseline_sem"] == pytest.approx(
            scipy.stats.sem(b)
        )
        assert rec["difference"] == pytest.approx(a.mean() - b.mean())
        raw[agent, task] = scipy.stats.ttest_ind(a, b, equal_var=False).pvalue
        assert rec["p_value"] == pytest.approx(raw[agent, task])
    # the family: 2 comparisons x 2 tasks, less td3+expectile on MountainCar (no runs): 3 tests, Holm's
    # k-th smallest raw p times (3 - k + 1), kept monotone
    ps = sorted(raw.values())
    holm = np.minimum(np.maximum.accumulate([(3 - k) * p for k, p in enumerate(ps)]), 1.0)
    for (agent, task), p in raw.items():
        rec = record(t, row="task", agent=agent, task=task)
        assert rec["p_adjusted"] == pytest.approx(holm[ps.index(p)]) and rec["correction"] == "holm"
        assert rec["significant"] == (rec["p_adjusted"] < 0.05)
    untested = record(t, row="task", agent="td3+expectile", task=MC)
    assert untested["p_value"] is None and untested["agent_n"] == 0 and not untested["significant"]
    assert untested["verdict"] == "no test: no runs of td3+expectile"
    assert "3 tests made" in t.caption and "2 comparisons x 2 tasks" in t.caption
    assert "Holm-adjusted" in t.caption and "p_adj < 0.05" in t.caption
    assert "Declared in experiment.toml before the runs" in t.caption
    # bold "differs" exactly where the adjusted p is below alpha (Pendulum's bon: raw p ~ 0.002)
    rows = {(r[0].text, r[1].text): r for r in t.rows}
    assert rows["td3+bon:n=64 vs td3", P][-1] == Cell("differs", bold=True)
    assert rows["td3+bon:n=64 vs td3", MC][-1] == Cell("no significant difference")
    # the declared aggregate: IQM (scipy's 25% trimmed mean) of reference-normalized finals over the tasks
    # both sides ran x their seeds
    ref = {task: registry.get_task(task).normalizer for task in (P, MC)}

    def normalized(agent: str, *tasks: str) -> np.ndarray:
        return np.concatenate([(last_two(agent, x) - ref[x].low) / (ref[x].high - ref[x].low) for x in tasks])

    agg = record(t, row="aggregate", agent="td3+bon:n=64")
    want = scipy.stats.trim_mean(normalized("td3+bon:n=64", P, MC), 0.25)
    base = scipy.stats.trim_mean(normalized("td3", P, MC), 0.25)
    assert (agg["statistic"], agg["tasks"]) == ("iqm", 2)
    assert agg["agent_value"] == pytest.approx(want) and agg["baseline_value"] == pytest.approx(base)
    assert agg["difference"] == pytest.approx(want - base)
    exp = record(t, row="aggregate", agent="td3+expectile")  # it ran Pendulum only: both sides over that task
    assert exp["tasks"] == 1 and exp["baseline_value"] == pytest.approx(
        scipy.stats.trim_mean(normalized("td3", P), 0.25)
    )
    # table 3's interval rule: at 3 seeds x 2 tasks the measured coverage decides
    supported = stats.interval_supported("iqm", 3, 2)
    assert (agg["agent_interval"] == "too few seeds") == (not supported)
    assert (TOO_FEW_SEEDS in rows["td3+bon:n=64 vs td3", "IQM over 2 tasks"][2].text) == (not supported)


def test_the_declared_settings_win_over_the_flags(classic_store: Path) -> None:
    plain, _ = with_declared(classic_store, declared())
    flags = dict(
        last_k=1, normalize="paper", alpha=0.5, correction="none", all_runs=True, baseline="td3+bon:n=4"
    )
    flagged, meta = with_declared(classic_store, declared(), **flags)
    assert flagged[0].records == plain[0].records and flagged[0].caption == plain[0].caption
    # completed runs only: td3's failed seed 3 counts in table 2 under --all-runs, never in the analysis
    assert record(flagged[0], row="task", agent="td3+bon:n=64", task=P)["baseline_mean"] == pytest.approx(
        -950
    )
    assert record(table(flagged, "final"), agent="td3", task=P)["mean"] == pytest.approx((-2700 + 0) / 4)
    assert meta["last_k"] == 1 and meta["analysis"].startswith("declared in experiment.toml before the runs")
    # another declaration changes the table: uncorrected at alpha 0.001
    strict = with_declared(classic_store, declared(correction="none", alpha=0.001))[0][0]
    tested = [r for r in strict.records if r["row"] == "task" and r["p_value"] is not None]
    assert len(tested) == 3 and all(r["p_adjusted"] == r["p_value"] for r in tested)
    assert all(r["significant"] == (r["p_value"] < 0.001) for r in tested)
    assert "uncorrected" in strict.caption and "p_adj < 0.001" in strict.caption
    # paper normalization: min-max over the compared agents' finals (td3+bon:n=4 is not compared)
    paper = with_declared(classic_store, declared(normalize="paper", aggregate="mean"))[0][0]
    span = {P: (-1050, -250), MC: (0, 21)}  # td3's lowest, bon:n=64's highest, less 50 (last-k 2)
    scaled = {x: (last_two("td3+bon:n=64", x) - lo) / (hi - lo) for x, (lo, hi) in span.items()}
    got = record(paper, row="aggregate", agent="td3+bon:n=64")["agent_value"]
    assert got == pytest.approx(np.mean([scaled[P].mean(), scaled[MC].mean()]))
    # every other table is exploratory; without an analysis nothing says so
    assert all("Exploratory: not among the comparisons experiment.toml" in x.caption for x in flagged[1:])
    assert [x.key for x in flagged[1:]] == [x.key for x in build_tables(load(classic_store))]
    board = load(classic_store)
    for fmt in ("markdown", "json", "csv"):
        assert "xploratory" not in render(fmt, build_tables(board), metadata(board), [])


def test_a_declared_agent_without_completed_runs_is_a_row_not_an_error(classic_store: Path) -> None:
    comparisons = (("sac+expectile", "sac"), ("td3+bon:n=64", "sac"), ("vi-td3", "td3"))
    t = with_declared(classic_store, declared(comparisons=comparisons))[0][0]
    missing = [r for r in t.records if r["row"] == "missing"]
    assert [(r["comparison"], r["agent"], r["baseline"]) for r in missing] == [
        (1, "sac+expectile", "sac"),
        (2, "td3+bon:n=64", "sac"),
    ]
    assert missing[0]["note"] == "not tested: no completed runs of sac+expectile and sac in the store"
    assert missing[1]["note"] == "not tested: no completed runs of sac in the store"
    row = next(r for r in t.rows if r[0].text == "td3+bon:n=64 vs sac")
    assert [c.text for c in row[2:4]] == ["\u2014", "no completed runs"]
    # `vi-td3` meets the board's td3+expectile row by canonical spec; its one test is the whole family
    rec = record(t, row="task", agent="td3+expectile", task=P)
    assert rec["agent_spec"] == "vi-td3" and rec["comparison"] == 3 and rec["p_value"] is not None
    assert "1 test made" in t.caption and "3 comparisons x 2 tasks" in t.caption
    assert rec["p_adjusted"] == pytest.approx(rec["p_value"])  # Holm over one test


def test_a_declared_spec_meets_its_her_rows_and_their_baseline(tmp_path: Path) -> None:
    """On a goal-conditioned task `["td3+expectile", "td3"]` compares the rows `td3+expectile/her` and
    `td3/her` (the label's variant pairs the sides), not a row without HER."""
    task = "robotics/FetchReach-v1"
    with Store(tmp_path / "s.db") as store:
        for agent, her, rates in (
            ("td3", "future", [0.2, 0.3, 0.4]),
            ("td3+expectile", "future", [0.8, 0.9, 1.0]),
            ("td3", None, [0.0, 0.0, 0.1]),
        ):
            for seed, rate in enumerate(rates):
                key = f"{agent}|{her}|{seed}"
                config = {} if her is None else {"her": her}
                store.upsert_run(
                    key=key,
                    suite="sparse",
                    task_id=task,
                    task_version=1,
                    agent=agent,
                    config=config,
                    seed=seed,
                    budget=BUDGET,
                )
                store.mark_running(key)
                store.finish_run(key, "completed")
                wins = round(rate * 10)
                for step in (1000, 2000):
                    successes = [True] * wins + [False] * (10 - wins)
                    store.add_evaluation(
                        key,
                        step=step,
                        updates=0,
                        wall_s=1.0,
                        returns=[-1.0] * 10,
                        lengths=[50] * 10,
                        successes=successes,
                    )
    t = with_declared(tmp_path / "s.db", declared(comparisons=(("td3+expectile", "td3"),)))[0][0]
    (rec,) = [r for r in t.records if r["row"] == "task"]
    assert (rec["agent"], rec["baseline"]) == ("td3+expectile/her", "td3/her")
    assert rec["baseline_mean"] == pytest.approx(0.3) and rec["agent_mean"] == pytest.approx(0.9)
    # td3 without HER has no td3+expectile beside it: its own comparison, saying so
    (missing,) = [r for r in t.records if r["row"] == "missing"]
    assert (missing["agent"], missing["baseline"]) == ("td3+expectile", "td3")


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (None, "no such file"),
        ("suite = [", "not valid TOML"),
        ('suite = "classic"\n', "declares no [analysis] table, which leaderboard --config reports"),
        ('sute = "classic"\n', "unknown key 'sute' (did you mean 'suite'?)"),
        (
            '[analysis]\ncomparisons = [["td3+bon:n=64", "td3"]]\nalpha = 2\n',
            "[analysis]: alpha = 2: expected a number in (0, 1)",
        ),
        (
            'agents = ["td3"]\n[analysis]\ncomparisons = [["td3+bon:n=64", "td3"]]\n',
            "names 'td3+bon:n=64', which is not one of the file's agents; valid: td3",
        ),
    ],
    ids=["missing", "toml", "no-analysis", "key", "alpha", "agents"],
)
def test_a_bad_config_is_one_line_exit_2(
    classic_store: Path, tmp_path: Path, content: str | None, message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    from viac_bench.cli.main import main

    path = tmp_path / "experiment.toml"
    if content is not None:
        path.write_text(content)
    assert main(["leaderboard", "--config", str(path), "--store", str(classic_store)]) == 2
    err = capsys.readouterr().err
    assert message in err and str(path) in err and err.count("\n") == 1, err


def test_the_files_store_and_suite_stand_in_for_missing_flags(
    classic_store: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """The file's relative store is relative to the current folder (as for `run --config`), not to the
    file; --store and --suite win over the file's keys."""
    from viac_bench.cli.main import main

    fill_classic(tmp_path / "results.db")
    (tmp_path / "board").mkdir()
    (tmp_path / "board" / "experiment.toml").write_text(EXPERIMENT)
    monkeypatch.chdir(tmp_path)
    assert main(["leaderboard", "--config", "board/experiment.toml", "--format", "json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["meta"]["store"] == "results.db" and doc["tables"][0]["key"] == "confirmatory"
    monkeypatch.chdir(tmp_path / "board")
    assert main(["leaderboard", "--config", "experiment.toml"]) == 2
    assert "no store at 'results.db'" in capsys.readouterr().err
    (tmp_path / "board" / "experiment.toml").write_text(EXPERIMENT.replace('"classic"', '"dmc"'))
    assert main(["leaderboard", "--config", "experiment.toml", "--store", str(classic_store)]) == 2
    assert "no runs of suite 'dmc'" in capsys.readouterr().err
    args = ["--config", "experiment.toml", "--store", str(classic_store), "--suite", "classic"]
    assert main(["leaderboard", *args, "--format", "json"]) == 0
    assert json.loads(capsys.readouterr().out)["meta"]["store"] == str(classic_store)


def test_the_declared_settings_are_the_other_tables_defaults(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """Without a flag, every table takes the file's last-k, normalizer, alpha and correction, so table 2's
    final performance is the confirmatory table's; a flag given wins for the exploratory tables."""
    from viac_bench.cli.main import main

    fill_classic(tmp_path / "results.db")
    declared_text = EXPERIMENT + 'normalize = "paper"\nalpha = 0.2\ncorrection = "none"\n'
    (tmp_path / "experiment.toml").write_text(declared_text)
    monkeypatch.chdir(tmp_path)

    def board(*flags: str) -> tuple[dict, float]:
        assert main(["leaderboard", "--config", "experiment.toml", "--format", "json", *flags]) == 0
        doc = json.loads(capsys.readouterr().out)
        final = next(t for t in doc["tables"] if t["key"] == "final")
        td3 = record(Table("final", "", "", [], records=final["records"]), agent="td3", task=P)["mean"]
        return doc["meta"], td3

    meta, td3 = board()
    assert (meta["last_k"], meta["normalize"]) == (2, "paper") and td3 == pytest.approx(
        last_two("td3", P).mean()
    )
    assert meta["significance"].startswith("alpha 0.2, p-values not adjusted"), meta["significance"]
    meta, td3 = board("--last-k", "1", "--normalize", "reference", "--alpha", "0.05", "--correction", "holm")
    assert (meta["last_k"], meta["normalize"]) == (1, "reference") and td3 == pytest.approx(
        np.mean(FINALS["td3", P])
    )
    assert meta["significance"].startswith("alpha 0.05, p-values adjusted by Holm"), meta["significance"]


@pytest.mark.slow
def test_cli_config_end_to_end_in_every_format(tmp_path: Path) -> None:
    """`leaderboard --config experiment.toml` in the board's folder: the file's relative store, its suite
    and its analysis; the flags still rule the exploratory tables."""
    fill_classic(tmp_path / "results.db")
    (tmp_path / "experiment.toml").write_text(EXPERIMENT)
    run = lambda *args: cli("leaderboard", "--config", "experiment.toml", *args, cwd=tmp_path)  # noqa: E731
    md = run("--last-k", "1")
    assert md.returncode == 0, md.stderr
    text = md.stdout
    assert text.index("## Confirmatory analysis") < text.index("## 1. Normalized")
    header = text.split("\n## ", 1)[0]
    assert "- **analysis**: declared in experiment.toml before the runs: td3+bon:n=64 vs td3;" in header
    assert "every other table's tests are exploratory" in header
    # the file plans the whole classic suite; the store has two of its four tasks
    assert "correction holm over 3 tests (of 12 planned);" in header
    unrun = "classic/InvertedPendulum-v1, classic/InvertedDoublePendulum-v1 (2 of the 4 planned tasks)"
    assert (
        f"Planned in experiment.toml but without a run counted here, so outside the family: {unrun}" in text
    )
    assert text.count("Exploratory: not among the comparisons experiment.toml declared") == 9
    assert "| td3+bon:n=64 vs td3 | classic/Pendulum-v1 | -350.0 ± 57.7 | -950.0 ± 57.7 |" in text
    assert "**differs**" in text and "not tested: no completed runs of sac+expectile and sac" in text
    doc = json.loads(run("--format", "json", "--normalize", "paper").stdout)
    first, rest = doc["tables"][0], doc["tables"][1:]
    assert first["key"] == "confirmatory" and doc["meta"]["normalize"] == "paper"
    assert record(Table("c", "", "", [], records=first["records"]), row="task", task=P)["agent_n"] == 3
    assert all("Exploratory" in x["caption"] for x in rest) and doc["meta"]["analysis"].startswith("declared")
    rows = list(csv.DictReader(io.StringIO(run("--format", "csv").stdout)))
    assert any(r["table"] == "meta" and r["field"] == "analysis" for r in rows)
    assert {r["row"] for r in rows if r["table"] == "confirmatory"} == {"task", "aggregate", "missing"}
    page = run("--format", "html").stdout
    assert page.index("<section id='confirmatory'>") < page.index("<section id='normalized'>")
    assert "<a href='#confirmatory'>Confirmatory analysis</a>" in page and "<b>differs</b>" in page


def test_every_export_states_each_tasks_normalizer(tmp_path: Path) -> None:
    """low, high and where they come from, as the normalized scores used them, in every format."""
    import shutil

    store = tmp_path / "r.db"
    shutil.copy(Path(__file__).resolve().parents[1] / "leaderboard" / "classic-quick" / "results.db", store)
    board = load(store)
    meta = metadata(board)
    for task in board.tasks:
        ref = registry.get_task(task).normalizer
        assert meta["normalizers"][task] == {"low": ref.low, "high": ref.high, "source": ref.source}
    tables = build_tables(board)
    assert json.loads(render("json", tables, meta, [], None))["meta"]["normalizers"] == meta["normalizers"]
    low = f"low: {meta['normalizers'][board.tasks[0]]['low']}"
    for fmt in ("markdown", "csv", "html"):
        assert low in render(fmt, tables, meta, [], None), fmt


# --- several suites in one store ------------------------------------------------------------------------


def interrupted_sparse(path: Path) -> None:
    """What an interrupted `run --suite sparse` leaves: runs planned, one interrupted after an evaluation,
    none completed."""
    with Store(path) as store:
        key = declare(store, "sparse", "robotics/FetchReach-v1", "td3", 0, status="interrupted")
        store.add_evaluation(key, step=1000, updates=1000, wall_s=1.0, returns=[0.0], lengths=[50])
        for seed in (1, 2):
            store.upsert_run(
                key=f"sparse|pending|{seed}",
                suite="sparse",
                task_id="robotics/FetchReach-v1",
                task_version=1,
                agent="td3",
                config={},
                seed=seed,
                budget=BUDGET,
            )


def _export(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], folder: Path, *args: str
) -> tuple[int, str, str]:
    from viac_bench.cli.main import main

    monkeypatch.chdir(folder)  # the store by one relative name, so its exports name it alike
    code = main(["leaderboard", "--store", "results.db", *args])
    out, err = capsys.readouterr()
    return code, out, err


SPARSE_LEFT_OUT = "no completed runs with evaluations (1 interrupted, 2 pending)"


@pytest.mark.parametrize("fmt", ["markdown", "csv", "json", "html"])
def test_a_suite_with_no_completed_run_is_left_out_and_named(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], fmt: str
) -> None:
    """After an interrupted sparse campaign beside a completed classic one, the board is the classic board
    as a store of classic alone gives it, plus the suite left out and why (stderr and the provenance)."""
    alone, both = tmp_path / "alone", tmp_path / "both"
    for folder in (alone, both):
        folder.mkdir()
        fill_classic(folder / "results.db")
    interrupted_sparse(both / "results.db")
    code, expected, err = _export(monkeypatch, capsys, alone, "--format", fmt)
    assert code == 0 and err == ""
    code, text, err = _export(monkeypatch, capsys, both, "--format", fmt)
    assert code == 0 and err == f"viac-bench leaderboard: suite sparse left out: {SPARSE_LEFT_OUT}\n"
    if fmt == "json":
        want, got = json.loads(expected), json.loads(text)
        assert got["meta"] == {**want["meta"], "skipped_suites": {"sparse": SPARSE_LEFT_OUT}}
        assert got["tables"] == want["tables"]
    elif fmt == "csv":
        want_rows, got_rows = (
            list(csv.DictReader(io.StringIO(expected))),
            list(csv.DictReader(io.StringIO(text))),
        )
        skip = {"table": "meta", "field": "skipped_suites", "value": f"sparse: {SPARSE_LEFT_OUT}"}
        (extra,) = [r for r in got_rows if r["field"] == "skipped_suites"]
        assert {k: v for k, v in extra.items() if v} == skip
        assert [r for r in got_rows if r is not extra] == want_rows
    else:
        bullet = (
            f"- **skipped\\_suites**: sparse: {SPARSE_LEFT_OUT}"
            if fmt == "markdown"
            else f"<li><b>skipped_suites</b>: sparse: {SPARSE_LEFT_OUT}</li>"
        )
        lines = text.splitlines()
        assert bullet in lines
        lines.remove(bullet)
        assert lines == expected.splitlines()


def _ids(page: str) -> tuple[list[str], list[str]]:
    """Every element id of an HTML page, and every in-page link's target."""
    from html.parser import HTMLParser

    ids: list[str] = []
    links: list[str] = []

    class Parser(HTMLParser):
        def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
            for name, value in attrs:
                if name == "id" and value:
                    ids.append(value)
                if name == "href" and value and value.startswith("#"):
                    links.append(value[1:])

    Parser().feed(page)
    return ids, links


def test_several_suites_with_completed_runs_get_a_section_each_in_every_format(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """Each suite's section is that suite's own board (`--suite X`); CSV rows and JSON sections say their
    suite; the HTML page's ids stay unique and its contents link to them."""
    fill_classic(tmp_path / "results.db")
    store_planned(tmp_path / "results.db", "dmc", "cheetah-run", {"td3": [300.0, 400.0]})
    interrupted_sparse(tmp_path / "results.db")
    left_out = f"viac-bench leaderboard: suite sparse left out: {SPARSE_LEFT_OUT}\n"
    one = {
        (suite, fmt): _export(monkeypatch, capsys, tmp_path, "--format", fmt, "--suite", suite)[1]
        for suite in ("classic", "dmc")
        for fmt in ("markdown", "csv", "json")
    }

    code, text, err = _export(monkeypatch, capsys, tmp_path, "--format", "json")
    doc = json.loads(text)
    assert code == 0 and err == left_out
    assert [s["suite"] for s in doc["suites"]] == ["classic", "dmc"]
    assert doc["skipped_suites"] == {"sparse": SPARSE_LEFT_OUT}
    for section in doc["suites"]:
        assert {k: v for k, v in section.items() if k != "suite"} == json.loads(one[section["suite"], "json"])

    code, text, _ = _export(monkeypatch, capsys, tmp_path, "--format", "csv")
    rows = list(csv.DictReader(io.StringIO(text)))
    assert code == 0 and list(rows[0])[:2] == ["suite", "table"]
    assert {r["suite"] for r in rows} == {"classic", "dmc", "sparse"}
    (skipped,) = [r for r in rows if r["suite"] == "sparse"]
    assert (skipped["table"], skipped["field"], skipped["value"]) == ("meta", "skipped", SPARSE_LEFT_OUT)
    for suite in ("classic", "dmc"):
        alone = list(csv.DictReader(io.StringIO(one[suite, "csv"])))
        mine = [r for r in rows if r["suite"] == suite]
        assert [{k: r[k] for k in alone[0]} for r in mine] == alone  # the other suites' columns empty
        assert not [v for r in mine for k, v in r.items() if v and k not in alone[0] and k != "suite"]

    code, text, _ = _export(monkeypatch, capsys, tmp_path)
    lines = text.splitlines()
    assert code == 0 and lines[0] == "# Leaderboard: suites classic, dmc"
    assert f"- **skipped\\_suites**: sparse: {SPARSE_LEFT_OUT}" in lines
    for suite in ("classic", "dmc"):
        start = lines.index(f"## Suite {suite}")
        alone = one[suite, "markdown"].splitlines()
        section = lines[start + 1 : start + len(alone)]
        # the suite's own board, each heading one level down
        assert section == [("#" + line if line.startswith("#") else line) for line in alone[1:]]

    code, page, _ = _export(monkeypatch, capsys, tmp_path, "--format", "html")
    ids, links = _ids(page)
    assert code == 0 and len(ids) == len(set(ids)) and set(links) <= set(ids)
    assert {"suite-classic", "suite-dmc", "classic-final", "dmc-final", "dmc-provenance"} <= set(ids)
    assert f"skipped suite sparse: {SPARSE_LEFT_OUT}" in page


def test_naming_a_suite_with_no_completed_run_is_one_line_naming_those_that_have(tmp_path: Path) -> None:
    store = tmp_path / "results.db"
    fill_classic(store)
    interrupted_sparse(store)
    proc = cli("leaderboard", "--store", str(store), "--suite", "sparse")
    assert proc.returncode == 2 and proc.stdout == "" and proc.stderr.count("\n") == 1, proc.stderr
    assert proc.stderr.strip().endswith(
        "has no completed runs with evaluations for suite 'sparse' (1 interrupted, 2 pending); suites that "
        "have: classic"
    )
    only_sparse = tmp_path / "sparse.db"
    interrupted_sparse(only_sparse)
    proc = cli("leaderboard", "--store", str(only_sparse))
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1
    assert proc.stderr.strip().endswith(
        "has no completed runs with evaluations for suite 'sparse' (1 interrupted, 2 pending)"
    )
    with Store(only_sparse) as s:
        declare(s, "classic", P, "td3", 0, status="failed")
    proc = cli("leaderboard", "--store", str(only_sparse), "--all-runs")
    assert proc.returncode == 0, proc.stderr  # the interrupted run's evaluation counts with --all-runs
    assert "suite classic left out: no runs with evaluations (1 failed)" in proc.stderr
    proc = cli("leaderboard", "--store", str(only_sparse))
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1
    assert proc.stderr.strip().endswith(
        "has no completed runs with evaluations in any of its suites (classic: 1 failed; sparse: 1 "
        "interrupted, 2 pending)"
    )


def test_the_planned_tasks_are_the_files_tasks_or_else_its_suites() -> None:
    """What the confirmatory table names as planned: `tasks` resolved in the suite, else the suite's own."""
    from viac_bench.report.data import suite_task_order as planned_tasks

    assert planned_tasks("classic", ["Pendulum", "InvertedPendulum"]) == [P, "classic/InvertedPendulum-v1"]
    assert planned_tasks("classic", None) == [t.id for t in registry.get_suite("classic").tasks]
    assert planned_tasks("classic", ["NoSuchTask"]) == []  # nothing named rather than a wrong count
    assert planned_tasks("no-such-suite", None) == []


def test_a_planned_task_without_runs_is_named_outside_the_family(classic_store: Path) -> None:
    board = load(classic_store, suite="classic")
    analysis = declared(comparisons=(("td3+bon:n=64", "td3"),))
    planned = [P, MC, "classic/InvertedPendulum-v1"]
    tables, meta = with_analysis(board, build_tables(board), metadata(board), analysis, "e.toml", planned)
    (note,) = tables[0].notes
    assert note.startswith("Planned in e.toml but without a run counted here, so outside the family: ")
    assert "classic/InvertedPendulum-v1 (1 of the 3 planned tasks)" in note
    assert "the family holds the 2 tests made, of the 3 the plan declared" in note
    assert "over 2 tests (of 3 planned)" in meta["analysis"]
    every, _ = with_analysis(board, build_tables(board), metadata(board), analysis, "e.toml", [P, MC])
    assert every[0].notes == []
