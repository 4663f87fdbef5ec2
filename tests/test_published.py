"""Published scores beside a board's (`viac-bench leaderboard --published`), on the classic store of
test_leaderboard (evaluations at steps 1000 and 2000; the step-1000 score is the final one minus 100)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from conftest import cli
from test_leaderboard import FINALS, P, fill_classic

from viac_bench.contracts.errors import UsageError
from viac_bench.core import registry
from viac_bench.report import load
from viac_bench.report.published import COLUMNS, published_table, read_published

REPO = Path(__file__).resolve().parents[1]
SHIPPED = sorted((REPO / "docs" / "published").glob("*.csv"))


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return fill_classic(tmp_path_factory.mktemp("published") / "results.db")


def write(path: Path, rows: list[dict[str, object]], columns: tuple[str, ...] = COLUMNS) -> Path:
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(columns), extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    return path


def row(**fields: object) -> dict[str, object]:
    base: dict[str, object] = {"method": "Their TD3", "compare": "td3", "source": "A 2020, Table 1"}
    return base | {"protocol": "1000 steps an episode", "seeds": "", **fields}


def test_each_row_stands_beside_its_agent_at_its_steps(store: Path, tmp_path: Path) -> None:
    rows = [
        row(task="Pendulum", steps=2000, mean=-950, std=100, seeds=10),  # by name within the suite
        row(task=P, steps=1000, mean=-800, std=150),  # by id
    ]
    published = read_published(write(tmp_path / "p.csv", rows))
    td3 = np.array(FINALS["td3", P])
    for last_k in (1, 2):  # the evaluation at the published steps, whatever table 2's final averages
        t = published_table(load(store, suite="classic", last_k=last_k), published, "p.csv")
        at_2000, at_1000 = t.records
        # each seed's evaluation at the published steps; std with ddof 1
        assert at_2000["mean"] == pytest.approx(td3.mean())
        assert at_2000["std"] == pytest.approx(td3.std(ddof=1))
        assert at_2000["n"] == 3 and at_2000["published_seeds"] == 10
        assert at_2000["difference"] == pytest.approx(td3.mean() + 950)
        assert at_2000["inside"] is True  # -900 against -950 +- 100
        assert at_1000["mean"] == pytest.approx((td3 - 100).mean())  # the evaluation at step 1000
        assert at_1000["inside"] is False and at_1000["published_seeds"] is None  # -1000 against -800 +- 150
    cells = [c.text for c in t.rows[0]]
    assert cells[:2] == [P, "2000"] and cells[-1] == "yes" and "(n=10)" in cells[2] and "(n=3)" in cells[3]
    assert t.notes == ["A 2020, Table 1: 1000 steps an episode"]


def test_rows_that_do_not_match_are_named_with_why(store: Path, tmp_path: Path) -> None:
    rows = [
        row(task="Walker2d", steps=2000, mean=1, std=1),
        row(task="Pendulum", steps=2000, mean=1, std=1, compare="sac"),
        row(task="Pendulum", steps=3000, mean=1, std=1),
        row(task="Pendulum", steps=2000, mean=-900, std=1),
    ]
    t = published_table(load(store, suite="classic"), read_published(write(tmp_path / "p.csv", rows)), "p")
    assert [r["published_steps"] for r in t.records] == [2000]
    notes = " ".join(t.notes)
    assert "(not a task of suite classic): Their TD3 at 2000 steps on Walker2d" in notes
    assert "(no sac on this board): Their TD3 at 2000 steps on Pendulum" in notes
    assert "(no evaluation of td3 at those steps): Their TD3 at 3000 steps on Pendulum" in notes


def test_a_row_meets_the_boards_agent_by_canonical_spec(store: Path, tmp_path: Path) -> None:
    """`compare` is matched as an experiment file's comparison is: an alias or another spelling of the spec
    stands beside the board's row, which the table names."""
    rows = [row(task="Pendulum", steps=2000, mean=-550, std=60, compare="vi-td3")]
    t = published_table(load(store, suite="classic"), read_published(write(tmp_path / "p.csv", rows)), "p")
    (rec,) = t.records
    assert rec["agent"] == "td3+expectile" and rec["n"] == 2
    assert rec["mean"] == pytest.approx(np.mean(FINALS["td3+expectile", P]))
    assert t.rows[0][3].text.startswith("td3+expectile: ")


def test_the_cli_appends_the_table_to_every_format(store: Path, tmp_path: Path) -> None:
    path = write(tmp_path / "p.csv", [row(task="Pendulum", steps=2000, mean=-900, std=10)])
    md = cli("leaderboard", "--store", str(store), "--published", str(path))
    assert md.returncode == 0, md.stderr
    assert "## 8. Published scores beside ours" in md.stdout
    as_json = cli("leaderboard", "--store", str(store), "--published", str(path), "--format", "json")
    table = next(t for t in json.loads(as_json.stdout)["tables"] if t["key"] == "published")
    assert table["records"][0]["difference"] == pytest.approx(0.0)


@pytest.mark.parametrize(
    ("columns", "fields", "message"),
    [
        (COLUMNS[:-1], {}, "no column protocol"),
        (COLUMNS, {"mean": "high"}, "line 2: mean 'high' is not a number"),
        (COLUMNS, {"std": "-3"}, "line 2: std '-3' is not a number of at least 0"),
        (COLUMNS, {"steps": "1e5"}, "line 2: steps '1e5' is not a whole number of at least 1"),
        (COLUMNS, {"seeds": "0"}, "line 2: seeds '0' is not a whole number of at least 1"),
        (COLUMNS, {"source": ""}, "line 2: source is empty"),
    ],
)
def test_a_bad_file_names_the_line_and_value(
    tmp_path: Path, columns: tuple[str, ...], fields: dict[str, object], message: str
) -> None:
    path = write(tmp_path / "bad.csv", [row(task="Pendulum", steps=2000, mean=1, std=1) | fields], columns)
    with pytest.raises(UsageError, match=message):
        read_published(path)


def test_the_cli_says_it_in_one_line_exit_2(store: Path, tmp_path: Path) -> None:
    path = write(tmp_path / "bad.csv", [row(task="Pendulum", steps=2000, mean="high", std=1)])
    proc = cli("leaderboard", "--store", str(store), "--published", str(path))
    assert proc.returncode == 2 and "mean 'high' is not a number" in proc.stderr, proc.stderr
    assert proc.stderr.count("\n") == 1
    missing = cli("leaderboard", "--store", str(store), "--published", str(tmp_path / "nope.csv"))
    assert missing.returncode == 2 and "cannot read it" in missing.stderr and missing.stderr.count("\n") == 1


@pytest.mark.parametrize("path", SHIPPED, ids=[p.name for p in SHIPPED])
def test_the_shipped_files_read_and_name_tasks_that_exist(path: Path) -> None:
    rows = read_published(path)
    assert rows
    for r in rows:
        registry.get_task(r.task, "dmc-planet")  # raises for a task the suite lacks
        assert r.std > 0 and r.source and r.protocol
