"""How every checker of `viac_bench.testing` reports: one `ConformanceError` listing every problem found,
a crash of the checked code among them, and a nested checker's report indented inside its caller's."""

import re

import pytest
from conftest import REPO

import viac_bench.testing
from viac_bench.testing import ConformanceError
from viac_bench.testing._shared import conformance, expecter, nested


def test_every_problem_is_listed_on_its_own_line_under_one_heading() -> None:
    with (
        pytest.raises(ConformanceError) as caught,
        conformance("task x/Y-v1", "the task interface") as problems,
    ):
        expect = expecter(problems)
        expect(True, "never listed")
        expect(False, "first")
        problems.append("second")
    assert str(caught.value) == "task x/Y-v1 breaks the task interface:\n  first\n  second"


def test_no_problem_raises_nothing() -> None:
    with conformance("agent td3", "the agent contract") as problems:
        expecter(problems)(True, "kept")
    assert problems == []


def test_a_crash_is_one_more_problem_after_those_found_before_it() -> None:
    with pytest.raises(ConformanceError) as caught, conformance("agent a", "the agent contract") as problems:
        problems.append("act left [-1, 1]")
        raise RuntimeError("update exploded")
    assert str(caught.value).splitlines()[1:] == [
        "  act left [-1, 1]",
        "  raised RuntimeError: update exploded",
    ]


def test_a_gathering_check_lets_a_crash_through_unchanged() -> None:
    """`catch=False` (check_suite, check_operator): the crash propagates as raised, not as a problem."""
    with (
        pytest.raises(KeyError, match="boom"),
        conformance("suite s", "its promises", catch=False) as problems,
    ):
        problems.append("noted before the crash")
        raise KeyError("boom")


def test_a_nested_report_is_indented_one_level_inside_its_callers() -> None:
    with pytest.raises(ConformanceError) as inner, conformance("task t", "the task interface") as problems:
        problems.extend(["a", "b"])
    with pytest.raises(ConformanceError) as outer, conformance("suite s", "its promises") as problems:
        problems.append(nested(inner.value))
    assert (
        str(outer.value) == "suite s breaks its promises:\n  task t breaks the task interface:\n    a\n    b"
    )


def test_every_name_the_repository_imports_from_the_package_is_public() -> None:
    """What plugins, tests, benchmarks and the docs import stays at `viac_bench.testing` (its `__all__`),
    wherever inside the package it is written."""
    imported: set[str] = set()
    for folder in ("tests", "examples", "benchmarks", "docs"):
        for path in (REPO / folder).rglob("*"):
            if path.suffix in (".py", ".md", ".sh") and path.is_file():
                for names in re.findall(r"from viac_bench\.testing import ([\w, ]+)", path.read_text()):
                    imported |= {n.strip() for n in names.split(",")}
    assert {"check_task", "check_agent", "random_batch"} <= imported  # the search found the imports
    assert imported <= set(viac_bench.testing.__all__)
    for name in viac_bench.testing.__all__:
        assert hasattr(viac_bench.testing, name), name
