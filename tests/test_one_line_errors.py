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
