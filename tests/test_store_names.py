"""Store names SQLite could read as URIs, and the checkpoint folder: checked before anything is created,
held by one driver.

This SQLite is built with URI names on (SQLITE_USE_URI), so `file:results.db?mode=memory`, given as a bare
name, was an in-memory database: a run "completed" and stored nothing; `r.db` and `file:r.db` were one file
under two locks. Every store name is a path."""

from __future__ import annotations

import os
import sqlite3
from pathlib import Path

import pytest
from conftest import cli
from run_helpers import cli_batch, declare_run

from viac_bench.contracts.errors import UsageError
from viac_bench.results.store import Store, file_uri
from viac_bench.run import checkpoint_folder

TINY_RUN = ["run", "--suite", "classic", "--tasks", "Pendulum", "--agents", "td3:hidden=16x16,batch_size=16"]
TINY_RUN += ["--seeds", "1", "--steps", "300", "--eval-every", "150", "--eval-episodes", "1"]
TINY_RUN += ["--learning-starts", "100", "--no-probe", "--workers", "1"]


@pytest.mark.parametrize("name", ["file:r.db?mode=memory", "file:r.db", "r.db#frag", "r%20.db?cache=shared"])
def test_a_name_sqlite_would_read_as_a_uri_is_the_file_of_that_name(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, name: str
) -> None:
    monkeypatch.chdir(tmp_path)
    with Store(name) as store:
        declare_run(store, "k1")
    assert (tmp_path / name).is_file()  # the file of exactly that name, in the current folder
    with Store(name, read_only=True) as store:  # and it persisted (mode=memory kept nothing)
        assert [r.key for r in store.runs()] == ["k1"]
    raw = sqlite3.connect(tmp_path / name)  # the plain file holds the row: no other file took it
    assert raw.execute("SELECT key FROM runs").fetchall() == [("k1",)]
    raw.close()


def test_r_db_and_file_r_db_are_two_stores_each_with_its_own_lock(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    with Store("r.db") as plain, Store("file:r.db") as prefixed:  # two files: both writers may hold them
        declare_run(plain, "plain")
        declare_run(prefixed, "prefixed")
    with Store("r.db", read_only=True) as a, Store("file:r.db", read_only=True) as b:
        assert [r.key for r in a.runs()] == ["plain"] and [r.key for r in b.runs()] == ["prefixed"]


def test_the_uri_of_a_path_encodes_what_sqlite_would_parse() -> None:
    uri = file_uri(Path("/x/file:r.db?mode=memory#y%"), "mode=ro")
    assert uri == "file:///x/file%3Ar.db%3Fmode%3Dmemory%23y%25?mode=ro"


def test_a_checkpoint_folder_held_by_one_driver_refuses_another(tmp_path: Path) -> None:
    folder = tmp_path / "checkpoints"
    with checkpoint_folder.hold(folder, tmp_path / "a.db"):
        with pytest.raises(UsageError) as err, checkpoint_folder.hold(folder, tmp_path / "b.db"):
            pass
        message = str(err.value)
        assert f"in use by another viac-bench run (pid {os.getpid()}, store '{tmp_path / 'a.db'}')" in message
        assert message.endswith("give this run a --checkpoint-dir of its own")
    with checkpoint_folder.hold(folder, tmp_path / "b.db"):  # released with the block
        pass
    assert list(folder.iterdir()) == []  # and the folder left as it was found


@pytest.mark.slow
def test_the_checkpoint_folder_is_checked_before_anything_is_created_and_held_by_one_driver(
    tmp_path: Path,
) -> None:
    afile = tmp_path / "a-file"
    afile.write_text("not a folder")
    held = tmp_path / "shared"
    calls = [
        [*TINY_RUN, "--store", str(tmp_path / "1.db"), "--checkpoint-dir", str(afile)],
        [*TINY_RUN, "--store", str(tmp_path / "2.db"), "--checkpoint-dir", str(afile / "sub")],
        [*TINY_RUN, "--store", str(tmp_path / "3.db"), "--checkpoint-dir", str(held / "checkpoints")],
    ]
    with checkpoint_folder.hold(held / "checkpoints", held / "other.db"):
        is_file, under_file, in_use = cli_batch(calls)
    for proc, needle in (
        (is_file, f"--checkpoint-dir '{afile}' is a file; give a folder"),
        (under_file, f"--checkpoint-dir '{afile / 'sub'}' cannot be created: '{afile}' is a file"),
        (in_use, f"is in use by another viac-bench run (pid {os.getpid()}, store '{held / 'other.db'}')"),
    ):
        assert proc.returncode == 2, proc.stderr
        assert needle in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert not (tmp_path / "1.db").exists() and not (tmp_path / "2.db").exists()  # nothing created
    assert afile.read_text() == "not a folder"


@pytest.mark.slow
def test_a_run_into_a_uri_like_store_name_is_stored_and_found_complete(tmp_path: Path) -> None:
    name = "file:results.db?mode=memory"
    first = cli(*TINY_RUN, "--store", name, cwd=tmp_path)
    assert first.returncode == 0, first.stderr
    with Store(tmp_path / name, read_only=True) as store:
        assert [r.status for r in store.runs()] == ["completed"]
        assert [e["step"] for e in store.evaluations()] == [150, 300]
    again = cli(*TINY_RUN, "--store", name, cwd=tmp_path)
    assert again.returncode == 0 and "1 already complete, 0 to run" in again.stdout, again.stdout
