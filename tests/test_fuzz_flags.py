"""The second fuzzer: every `run` flag and every experiment-file key given values of the wrong type, range
or encoding. Each command ends in one line and exit 2 and creates nothing. The command is aimed at a store
that cannot be created (its folder is a file), so a value that happens to be valid is refused there, after
every flag's own check, and no run ever starts."""

from __future__ import annotations

import contextlib
import io
import re
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st
from run_helpers import fuzz_settings

from viac_bench.cli import main as cli_module

SETTINGS = fuzz_settings(60)


@pytest.fixture(scope="module")
def flags() -> list[str]:
    """Every flag of `viac-bench run` that takes a value, read from its own help (so a new flag is fuzzed
    without a change here)."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.suppress(SystemExit):
        cli_module.build_parser().parse_args(["run", "--help"])
    found = sorted(set(re.findall(r"(--[a-z][a-z-]+) [A-Z{]", out.getvalue())))
    assert {"--steps", "--seeds", "--store", "--task-budget", "--vectorize-seeds", "--config"} <= set(found)
    return [f for f in found if f not in ("--store", "--config")]  # the store is the fixed refusal below


BAD_TEXT = st.one_of(
    st.sampled_from(["", "-1", "0", "1e999", "nan", "inf", "-inf", "2**64", "1.5", "abc", "x" * 300]),
    st.sampled_from(
        ["18446744073709551616", "-9223372036854775809", "td3+", "+", ":", "=", ",", "FetchReach:"]
    ),
    st.text(min_size=1, max_size=20).filter(lambda s: not s.startswith("-")),
    st.integers(min_value=-(2**70), max_value=2**70).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
)


def _refused(capsys: pytest.CaptureFixture[str], argv: list[str], folder: Path) -> None:
    before = sorted(p.name for p in folder.iterdir())
    try:
        code = cli_module.main(argv)
    except SystemExit as exc:  # argparse's own refusals exit from parse_args, as they do from the console
        code = exc.code if isinstance(exc.code, int) else 1
    out, err = capsys.readouterr()
    assert code == 2, (argv, code, out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in out + err, (argv, err)
    assert sorted(p.name for p in folder.iterdir()) == before, argv  # nothing created


@SETTINGS
@given(data=st.data(), value=BAD_TEXT)
def test_fuzz_every_run_flag_with_a_bad_value_is_one_line_and_creates_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], flags: list[str], data: st.DataObject, value: str
) -> None:
    flag = data.draw(st.sampled_from(flags))
    blocker = tmp_path / "a-file"
    blocker.touch()
    argv = ["run", "--suite", "classic", "--tasks", "Pendulum", "--agents", "td3", "--no-probe"]
    argv += ["--store", str(blocker / "r.db"), f"{flag}={value}"]
    _refused(capsys, argv, tmp_path)


TOML_VALUES = st.sampled_from(
    [
        "-1",
        "0",
        "1e300",
        "nan",
        "inf",
        "true",
        '""',
        '"abc"',
        "[]",
        "[1, 2]",
        '["a", 1]',
        "{}",
        "{ x = 1 }",
        "18446744073709551616",
        "1979-05-27",
        '"\\u0000"',
        '"\\ud7ff\\u2028"',
    ]
)


@SETTINGS
@given(data=st.data(), value=TOML_VALUES)
def test_fuzz_every_experiment_file_key_with_a_bad_value_is_one_line_and_creates_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], flags: list[str], data: st.DataObject, value: str
) -> None:
    key = data.draw(st.sampled_from(flags)).removeprefix("--")
    blocker = tmp_path / "a-file"
    blocker.touch()
    config = tmp_path / "experiment.toml"
    text = 'suite = "classic"\ntasks = ["Pendulum"]\nagents = ["td3"]\nno-probe = true\n'
    text += f'store = "{blocker / "r.db"}"\n'
    text += f"{key} = {value}\n" if key != "task-budget" else f"[task-budget]\nPendulum = {value}\n"
    config.write_text(text, encoding="utf-8")
    _refused(capsys, ["run", "--config", str(config)], tmp_path)


@pytest.mark.parametrize(
    "raw",
    [b'suite = "classic"\n# \xff\xfe not UTF-8\n', b"\xef\xbb\xbfsuite = 1\n", b'suite = "classic\x00"\n'],
    ids=["latin-bytes", "bom-and-bad-type", "nul"],
)
def test_an_experiment_file_of_bad_bytes_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], raw: bytes
) -> None:
    config = tmp_path / "experiment.toml"
    config.write_bytes(raw)
    _refused(capsys, ["run", "--config", str(config)], tmp_path)
