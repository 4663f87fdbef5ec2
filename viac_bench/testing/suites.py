"""`check_suite`: every task of a suite keeps its interface, and the suite its own promises."""

from __future__ import annotations

from typing import Any

from viac_bench.contracts import Suite
from viac_bench.core import agentspec
from viac_bench.testing._shared import ConformanceError, conformance, nested
from viac_bench.testing.multiagent import check_multiagent_task
from viac_bench.testing.tasks import check_task


def check_suite(suite: Suite, **kwargs: Any) -> None:
    """`check_task` (with `kwargs`) on every task of a suite (and `check_multiagent_task` on its multi-agent
    ones), plus the suite's own promises: every preset's
    budget resolves for every task, and the default agents (and each preset's own comparison,
    `Suite.preset_agents`) are valid specs of registered agents.

    Raises one `ConformanceError` for the whole suite, listing every problem of every task."""
    # Each step catches what the suite's own code raises; a crash elsewhere is not the suite's to report.
    with conformance(f"suite {suite.name}", "its promises", catch=False) as problems:
        _check_agents(suite, problems)
        for t in suite.tasks:
            _check_budgets(suite, t, problems)
            checks = (check_task, check_multiagent_task) if t.multiagent else (check_task,)
            for check in checks:
                try:
                    check(t, **kwargs)
                except ConformanceError as exc:
                    problems.append(nested(exc))


def _check_agents(suite: Suite, problems: list[str]) -> None:
    """The default agents and each preset's own comparison are valid specs of registered agents."""

    comparisons = {"default agent": suite.default_agents}
    comparisons.update({f"preset {p!r} agent": agents for p, agents in suite.preset_agents.items()})
    for what, agents in comparisons.items():
        for spec in agents:
            try:
                agentspec.parse(spec)
            except Exception as exc:  # noqa: BLE001 - an unknown or broken agent is one more broken promise
                problems.append(f"{what} {spec!r}: {type(exc).__name__}: {exc}")


def _check_budgets(suite: Suite, task: Any, problems: list[str]) -> None:
    """Every preset's budget resolves for `task`."""
    for preset in suite.presets:
        try:
            suite.budget(preset, task)
        except Exception as exc:  # noqa: BLE001
            problems.append(f"task {task.id}: preset {preset!r}: {type(exc).__name__}: {exc}")
