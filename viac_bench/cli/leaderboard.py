"""`viac-bench leaderboard`: the store's results as the paper's tables, in one of four formats, with plots.

Without `--suite`, every suite of the store with runs that count is ranked, one section each (a store of one
such suite gives the one-suite export), and each suite left out (no completed run: an interrupted campaign)
is named with why, on stderr and in the export.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING, TypeVar, cast

from viac_bench.cli.run import add_arguments
from viac_bench.contracts.errors import UsageError
from viac_bench.results.store import DEFAULT_STORE
from viac_bench.run import experiment

if TYPE_CHECKING:
    from viac_bench.report.data import Normalize
    from viac_bench.run.experiment import Analysis

_T = TypeVar("_T")


def _cmd_leaderboard(args: argparse.Namespace) -> int:
    # lazy: the leaderboard pulls in numpy, scipy and matplotlib, which no other command needs
    from viac_bench.report import Section, build_tables, load_suites, metadata, render, render_suites
    from viac_bench.report.confirmatory import with_analysis
    from viac_bench.report.data import suite_task_order
    from viac_bench.report.plots import make_plots
    from viac_bench.report.published import published_table, read_published

    analysis, file_store, file_suite, file_tasks = (
        read_config(args.config) if args.config else (None, None, None, None)
    )
    store = args.store or file_store or str(DEFAULT_STORE)
    targets = export_targets(args.out, args.format, args.out_dir)  # format -> file (None: stdout)
    for target in targets.values():
        if target is not None:
            refuse_store_as_output(target, Path(store))
    published = read_published(args.published) if args.published else None
    # The declared analysis defines the board's final performance, normalizer and tests: the other tables
    # follow it too unless a flag says otherwise, so table 2's "final" is the confirmatory table's.
    found = load_suites(
        store,
        suite=args.suite or file_suite,
        # read_analysis checked the file's value against the same choices as the flag's
        normalize=cast(
            "Normalize", _flag_or(args.normalize, analysis.normalize if analysis else None, "reference")
        ),
        baseline=args.baseline,
        last_k=_flag_or(args.last_k, analysis.last_k if analysis else None, 1),
        all_runs=args.all_runs,
        alpha=_flag_or(args.alpha, analysis.alpha if analysis else None, ALPHA),
        correction=_flag_or(args.correction, analysis.correction if analysis else None, CORRECTION),
    )
    plots_dir = Path(args.plots) if args.plots else Path(args.out_dir) / "plots" if args.out_dir else None
    if plots_dir is not None and plots_dir.exists() and not plots_dir.is_dir():
        flag = "--plots" if args.plots else "--out-dir's plots folder"
        raise UsageError(f"{flag} {str(plots_dir)!r} is a file; give a folder")
    # HTML embeds the plots, so it draws them even without --plots; Markdown links only written files.
    want_plots = plots_dir is not None or "html" in targets
    several = len(found.boards) > 1
    sections = []
    for board in found.boards:
        tables, meta = build_tables(board), metadata(board)
        if published is not None:
            tables.append(published_table(board, published, args.published))
        if analysis is not None:
            planned = suite_task_order(board.suite, file_tasks)
            tables, meta = with_analysis(board, tables, meta, analysis, args.config, planned)
        # several suites' plots go to a folder each: their file names are the same
        folder = plots_dir / board.suite if plots_dir is not None and several else plots_dir
        plots = make_plots(board, folder) if want_plots else []
        sections.append(Section(board.suite, tables, meta, plots))
    for suite, why in found.skipped.items():
        print(f"viac-bench leaderboard: suite {suite} left out: {why}", file=sys.stderr)
    for fmt, out in targets.items():
        link_base = out.parent if out else Path.cwd()
        if several:
            text = render_suites(fmt, sections, found.skipped, link_base=link_base)
        else:
            (one,) = sections
            # a one-suite board is the export it always was; suites left out are named in its provenance
            shown = {**one.meta, "skipped_suites": found.skipped} if found.skipped else one.meta
            text = render(fmt, one.tables, shown, one.plots, link_base=link_base)
        if out is None:
            sys.stdout.write(text)
            continue
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
            out.write_text(text, encoding="utf-8")
        except OSError as exc:
            flag = "--out-dir" if args.out_dir else "--out"
            raise UsageError(f"cannot write {flag} {str(out)!r}: {exc}") from exc
    return 0


#: The files `--out-dir` writes, one per export format.
OUT_DIR_FILES = {
    "markdown": "leaderboard.md",
    "html": "leaderboard.html",
    "csv": "leaderboard.csv",
    "json": "leaderboard.json",
}


def export_targets(out: str | None, fmt: str | None, out_dir: str | None) -> dict[str, Path | None]:
    """Each export to write and its file (None: standard output): `--out-dir`'s four files, or the one
    export `--format` and `--out` name (`export_format`). `--out-dir` with either is a one-line UsageError."""
    if out_dir is None:
        path = Path(out) if out else None
        return {export_format(fmt, path): path}
    if out is not None or fmt is not None:
        given = " and ".join(f for f, v in (("--out", out), ("--format", fmt)) if v is not None)
        raise UsageError(f"--out-dir writes every format, each to its own file; give it without {given}")
    folder = Path(out_dir)
    if folder.exists() and not folder.is_dir():
        raise UsageError(f"--out-dir {out_dir!r} is a file; give a folder")
    return {f: folder / name for f, name in OUT_DIR_FILES.items()}


#: The exports' formats by the file name suffixes that say them.
FORMAT_OF_SUFFIX = {".md": "markdown", ".markdown": "markdown", ".csv": "csv", ".json": "json"}
FORMAT_OF_SUFFIX |= {".html": "html", ".htm": "html"}


def export_format(flag: str | None, out: Path | None) -> str:
    """The export's format: `--format` where given, else the one `--out`'s suffix says, else Markdown. A
    `--format` that another known suffix of `--out` contradicts is a one-line UsageError (`--format csv --out
    board.json` would write CSV into a .json file)."""
    said = FORMAT_OF_SUFFIX.get(out.suffix.lower()) if out is not None else None
    if flag is not None and said is not None and said != flag:
        raise UsageError(
            f"--format {flag} but --out {str(out)!r} is named as a {said} file; leave out --format, or name "
            f"--out for {flag}"
        )
    return flag or said or "markdown"


def _flag_or(flag: _T | None, declared: _T | None, default: _T) -> _T:
    """A leaderboard setting: the flag where given, else the experiment file's `[analysis]` value, else the
    built-in default."""
    if flag is not None:
        return flag
    return declared if declared is not None else default


def read_config(path: str) -> tuple[Analysis, str | None, str | None, list[str] | None]:
    """The experiment file's `[analysis]`, and its `store`, `suite` and `tasks` keys (None where it sets
    none), the file checked as `viac-bench run --config` checks it. A missing or bad file, or one that
    declares no analysis, is a one-line UsageError naming the file."""

    values, _ = experiment.read(path, add_arguments)
    analysis = experiment.read_analysis(path)
    if analysis is None:
        keys = "aggregate, alpha, comparisons (required), correction, last-k, metric, normalize"
        raise UsageError(
            f"{path}: declares no [analysis] table, which leaderboard --config reports; add one, e.g. "
            f'[analysis] with comparisons = [["td3+expectile", "td3"]] (keys: {keys})'
        )
    return analysis, values.get("store"), values.get("suite"), values.get("tasks")


# viac_bench.results.stats' ALPHA, CORRECTIONS and CORRECTION, spelled out: importing stats loads scipy, which
# every other command would pay for (tests/test_leaderboard.py checks they agree).
ALPHA = 0.05
CORRECTIONS = ("holm", "bh", "none")
CORRECTION = "holm"


def _alpha(text: str) -> float:
    """``--alpha``: a significance level, strictly between 0 and 1 (argparse makes the error one line)."""
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not 0.0 < value < 1.0:
        raise argparse.ArgumentTypeError(f"{text!r} is not a significance level: give a number in (0, 1)")
    return value


def refuse_store_as_output(out: Path, store: Path) -> None:
    """`--out` must not be the store, its `-wal`/`-shm`/`-journal`, or any other SQLite file: writing the
    leaderboard there would destroy results (`UsageError`, exit 2, before anything is written)."""
    names = [store] + [store.with_name(store.name + suffix) for suffix in ("-wal", "-shm", "-journal")]
    for path in names:
        if out.resolve() == path.resolve() or (out.exists() and path.exists() and out.samefile(path)):
            raise UsageError(
                f"--out {str(out)!r} is the store {str(store)!r} or one of its files; give another"
            )
    if out.is_file():
        with out.open("rb") as f:
            if f.read(16) == b"SQLite format 3\x00":
                raise UsageError(
                    f"--out {str(out)!r} is a SQLite database (a store?); refusing to overwrite it"
                )


def configure(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "leaderboard",
        help="the paper's tables and robust statistics from a results store",
        description=(
            "Read a results store and write the leaderboard: normalized score, final performance per task "
            "(with Welch's t-test against each agent's baseline, p-values adjusted over each table's tests), "
            "robust aggregates with "
            "stratified-bootstrap intervals (scipy.stats), success rates, overestimation bias, compute cost "
            "and sweeps. Only completed runs count unless --all-runs is given. With --config, the analysis "
            "the board's experiment file declared before its runs comes first, as its confirmatory table; "
            "every other test is exploratory."
        ),
    )
    p.add_argument(
        "--config",
        metavar="FILE.toml",
        help="the board's experiment file: its [analysis] comes first, as the confirmatory table computed "
        "with the file's settings whatever the flags say, and every other table is labelled exploratory; "
        "its store and suite keys stand in for --store and --suite",
    )
    p.add_argument(
        "--store",
        help=f"the results store (default: the --config file's store, else {DEFAULT_STORE}; a relative path "
        "is relative to the current folder)",
    )
    p.add_argument(
        "--suite",
        help="the suite to rank (default: the --config file's suite, else every suite of the store with "
        "completed runs, one section each; the others are named as left out)",
    )
    p.add_argument(
        "--format",
        choices=("markdown", "csv", "json", "html"),
        help="the export (default: the one --out's name ends in, .md .csv .json .html, else markdown)",
    )
    p.add_argument("--out", help="write to this file instead of stdout")
    p.add_argument(
        "--out-dir",
        metavar="DIR",
        help="write every export, DIR/leaderboard.md, .html, .csv and .json, with the plots in DIR/plots "
        "(or --plots): a published board's files in one command",
    )
    p.add_argument(
        "--normalize",
        choices=("reference", "paper"),
        help="reference: each task's fixed normalizer; paper: min-max over the final scores (default: the "
        "--config file's [analysis] normalize, else reference)",
    )
    p.add_argument(
        "--baseline",
        metavar="SPEC",
        help="compare every agent with this one (default: the agent without its operators: td3 for td3+bon)",
    )
    p.add_argument("--plots", metavar="DIR", help="write the PNG plots here (Markdown links them)")
    p.add_argument(
        "--last-k",
        type=int,
        metavar="K",
        help="final performance = the mean of each seed's last K evaluations (default: the --config file's "
        "[analysis] last-k, else 1: the last)",
    )
    p.add_argument(
        "--alpha",
        type=_alpha,
        metavar="A",
        help="significance level of the tests against the baseline, in (0, 1) (default: the --config file's "
        f"[analysis] alpha, else {ALPHA})",
    )
    p.add_argument(
        "--correction",
        choices=CORRECTIONS,
        help="adjust each table's p-values over its tests: holm (Holm-Bonferroni), bh (Benjamini-Hochberg) "
        f"or none (default: the --config file's [analysis] correction, else {CORRECTION})",
    )
    p.add_argument(
        "--published",
        metavar="FILE.csv",
        help="scores papers publish (columns task, method, compare, steps, mean, std, seeds, source, "
        "protocol; docs/published/ has some): a last table shows each beside the board's agent it names, at "
        "the same env steps",
    )
    p.add_argument(
        "--all-runs",
        action="store_true",
        help="count runs of every status that have evaluations, not only completed",
    )
    p.set_defaults(func=_cmd_leaderboard)
