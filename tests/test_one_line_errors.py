"""Faults that gave a traceback where one line was promised: each is one line naming the bad value, exit 2,
and nothing is created."""

from __future__ import annotations

from pathlib import Path

import pytest

from viac_bench.cli import main as cli_module


def test_an_experiment_file_that_is_not_utf8_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    config = tmp_path / "latin1.toml"
    config.write_bytes('suite = "classic"\n# caf\u00e9, saved as Latin-1\n'.encode("latin-1"))
    store = tmp_path / "r.db"
    assert cli_module.main(["run", "--config", str(config), "--store", str(store)]) == 2
    err = capsys.readouterr().err
    assert err.splitlines() == [
        f"viac-bench: error: {config}: not UTF-8 (byte b'\\xe9' at offset 23); TOML files are UTF-8: save it "
        "as UTF-8"
    ]
    assert not store.exists()


@pytest.mark.parametrize("fmt", ["html", "markdown"])
def test_the_paper_normalization_of_a_one_agent_store_renders_without_a_warning(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], fmt: str
) -> None:
    """One agent: the paper's min-max over the agents has nothing to spread (its performance profiles were a
    zero-size array, and Markdown printed numpy's RuntimeWarnings)."""
    import warnings

    from run_helpers import declare_run

    from viac_bench.results.store import Store

    store = tmp_path / "r.db"
    with Store(store) as s:
        for seed in range(2):
            key = f"k{seed}"
            declare_run(
                s, key, seed=seed, config={}, budget={"steps": 2000, "eval_every": 1000, "eval_episodes": 1}
            )
            s.mark_running(key)
            for step in (1000, 2000):
                s.add_evaluation(
                    key, step=step, updates=step, wall_s=1.0, returns=[-500.0 + seed], lengths=[200]
                )
            s.finish_run(key, "completed")
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # numpy's "Mean of empty slice" and the like fail it
        code = cli_module.main(
            ["leaderboard", "--store", str(store), "--normalize", "paper", "--format", fmt]
        )
    out, err = capsys.readouterr()
    assert code == 0 and err == "", err
    assert "td3" in out
