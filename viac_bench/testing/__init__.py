"""Conformance checks a plugin author runs on their own tasks, agents and operators, and the helpers their
tests need (so a plugin's tests import nothing of viac-bench beyond this package and `viac_bench.contracts`).

    from viac_bench.testing import check_task, check_agent, check_operator, names, registered
    from viac_bench.testing import check_multiagent_task
    check_task(MY_SUITE.task("my-task"))
    check_multiagent_task(MY_SUITE.task("my-team-task"))  # a multi-agent task's own interface, too
    check_agent("my-algo+expectile")     # any registered algorithm, any operator
    check_operator("my-operator")        # with every registered algorithm
    with registered(MY_VARIANT):         # an AgentPlugin, OperatorPlugin or Suite, not installed
        check_agent(f"{MY_VARIANT.name}+bon:n=4")
    names("operators")                   # what is registered, e.g. to parametrize a test over it

Each check raises `ConformanceError` listing every broken promise it found, not only the first.

Import everything from here: one checker per module (`tasks`, `multiagent`, `suites`, `agents`,
`operators`), the helpers in `helpers`, is how the package is laid out, not an import path it promises.
"""

from viac_bench.testing._shared import ConformanceError
from viac_bench.testing.agents import REQUIRED_METRICS, check_agent
from viac_bench.testing.helpers import TEST_TEAM, Kind, build_agent, names, random_batch, registered
from viac_bench.testing.multiagent import check_multiagent_task
from viac_bench.testing.operators import check_operator
from viac_bench.testing.suites import check_suite
from viac_bench.testing.tasks import check_task

__all__ = [
    "REQUIRED_METRICS",
    "TEST_TEAM",
    "ConformanceError",
    "Kind",
    "build_agent",
    "check_agent",
    "check_multiagent_task",
    "check_operator",
    "check_suite",
    "check_task",
    "names",
    "random_batch",
    "registered",
]
