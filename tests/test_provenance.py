"""What a run records about where it ran: the commit and its local changes, and a host id that tells
machines apart."""

from __future__ import annotations

import subprocess
from pathlib import Path

from viac_bench.results.store import DIRTY_DIFF
from viac_bench.run import provenance as prov


def _git(repo: Path, *args: str) -> str:
    return subprocess.run(["git", "-C", str(repo), *args], check=True, capture_output=True, text=True).stdout


def test_a_dirty_checkout_records_its_diff_and_a_clean_one_records_none(tmp_path: Path) -> None:
    repo = tmp_path / "repo"
    repo.mkdir()
    _git(repo, "init", "-q")
    (repo / "learner.py").write_text("lr = 1e-3\n")
    (repo / "notes.txt").write_text("untracked files are not the code that ran\n")
    _git(repo, "add", "learner.py")
    _git(repo, "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q", "-m", "first")
    head = _git(repo, "rev-parse", "HEAD").strip()
    assert prov.git_state(repo) == (head, None)  # the untracked file leaves it clean
    (repo / "learner.py").write_text("lr = 3e-4\n")
    prov.git_state.cache_clear()
    commit, diff = prov.git_state(repo)
    assert commit == head + "+dirty"
    assert diff is not None and "-lr = 1e-3" in diff and "+lr = 3e-4" in diff
    assert prov.diff_hash(diff) == prov.diff_hash(_git(repo, "diff", "HEAD")) != prov.diff_hash("")
    prov.git_state.cache_clear()
    assert prov.git_state(tmp_path) == (None, None)  # not a checkout


def test_provenance_names_the_host_by_cpu_and_a_stable_machine_hash() -> None:
    record = prov.provenance(torch_threads=1)
    cpu, _, machine = record["host_id"].rpartition(" #")
    assert cpu == prov.cpu_model() and len(machine) == 12 and int(machine, 16) >= 0
    assert prov.provenance(torch_threads=1)["host_id"] == record["host_id"]  # the same machine, the same id
    # the commit's local changes travel with the record (to the store's attempts row) only when there are any
    assert (record[DIRTY_DIFF] is None) == (record["git_dirty_diff_sha256"] is None)
    if record[DIRTY_DIFF] is not None:
        assert record["git_dirty_diff_sha256"] == prov.diff_hash(record[DIRTY_DIFF])
        assert str(record["git_commit"]).endswith("+dirty")
