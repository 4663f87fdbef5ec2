"""The helpers a plugin's tests need beside the checks: what is registered, registering a plugin for a
`with` block, building an agent from its spec string, and random replay batches (for one agent or a team).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any, Literal

from viac_bench.contracts import AgentPlugin, Batch, OperatorPlugin, Suite
from viac_bench.core import agentspec, registry
from viac_bench.envs.multiagent import Team, split_team_obs, team_act_dim, team_obs_dim

Kind = Literal["suites", "agents", "operators"]


def names(kind: Kind) -> list[str]:
    """The names registered in `kind` (installed entry points and names registered in this process)."""
    return sorted(registry_of(kind).names())


@contextmanager
def registered(plugin: AgentPlugin | OperatorPlugin | Suite, package: str = "tests") -> Iterator[str]:
    """Register `plugin` under its own `name` for the `with` block, as an installed entry point would, and
    drop it afterwards: a plugin's tests check a variant (or the whole plugin) without installing it::

        with registered(AgentPlugin("mini-noisy", MiniConfig, NoisyMini, "a variant")) as name:
            check_agent(f"{name}+expectile")

    `package` is the provider `viac-bench list` would show. A name already registered is an error
    (`viac_bench.contracts.errors.DuplicateNameError`), as is what the entry point of its kind could not
    give."""
    kind: Kind = (
        "suites"
        if isinstance(plugin, Suite)
        else "agents"
        if isinstance(plugin, AgentPlugin)
        else "operators"
    )
    reg = registry_of(kind)
    reg.register(plugin.name, plugin, package)
    try:
        yield plugin.name
    finally:
        reg.unregister(plugin.name)


def registry_of(kind: Kind) -> Any:
    """The registry (`viac_bench.core.registry`) of `kind`."""

    regs = {"suites": registry.suites, "agents": registry.agents, "operators": registry.operators}
    if kind not in regs:
        raise ValueError(f"unknown kind {kind!r}; valid: {', '.join(regs)}")
    return regs[kind]


def build_agent(spec: str, obs_dim: int, act_dim: int, seed: int = 0, team: Team | None = None) -> Any:
    """The agent of spec string `spec` (`td3+bon:n=4`) for [obs_dim] observations and [act_dim] actions, built
    as `viac-bench run` builds it (a `viac_bench.contracts.Agent`). An algorithm that learns a team (matd3) is
    built
    on `team`, by default a team of one agent whose `TeamEnv` arrays have these sizes (an observation of
    obs_dim - 1 entries and the in-play flag, an action of act_dim), so a check written for single-agent
    agents runs on it unchanged."""

    parsed = agentspec.parse(spec)
    if parsed.learns_team and team is None:
        if obs_dim < 2:
            raise ValueError(
                f"a team learner's observation holds an in-play flag: obs_dim must be >= 2, got {obs_dim}"
            )
        team = Team(("agent_0",), (obs_dim - 1,), (act_dim,), "sum")
    return parsed.build(obs_dim, act_dim, seed, team=team)


#: The team an algorithm that learns a team is checked on when none is given: two agents whose sizes differ
#: (so padding is exercised), summed rewards.
TEST_TEAM = Team(("agent_0", "agent_1"), (3, 4), (2, 1), "sum")


def team_of(parsed: Any, team: Team | None, obs_dim: int, act_dim: int) -> tuple[Team | None, int, int]:
    """The team to check `parsed` on and the sizes of its `TeamEnv` arrays; (None, obs_dim, act_dim) for an
    algorithm that does not learn a team."""
    if not parsed.learns_team:
        return None, obs_dim, act_dim
    team = TEST_TEAM if team is None else team
    return team, team_obs_dim(team), team_act_dim(team)


def team_kwargs(team: Team | None) -> dict[str, Any]:
    """The keyword arguments that hand `team` to an `AgentPlugin.build` (none for a single-agent one)."""
    return {} if team is None else {"team": team}


def random_batch(
    obs_dim: int, act_dim: int, size: int, generator: Any, team: Team | None = None, out_of_play: float = 0.1
) -> Any:
    """A `viac_bench.contracts.Batch` of random transitions (about 10% terminated, 10% truncated). With
    `team`, observations are `TeamEnv`'s: each agent's row (zeros past its own size) and the in-play mask,
    an agent out of play (its row zeros, mask 0.0) with probability `out_of_play` at each state."""
    # lazy: torch, which the driver and the commands that never train do not import
    import torch

    g = generator
    batch = Batch(
        obs=torch.randn(size, obs_dim, generator=g),
        action=torch.rand(size, act_dim, generator=g) * 2 - 1,
        reward=torch.randn(size, generator=g),
        next_obs=torch.randn(size, obs_dim, generator=g),
        terminated=(torch.rand(size, generator=g) < 0.1).float(),
        truncated=(torch.rand(size, generator=g) < 0.1).float(),
    )
    if team is None:
        return batch
    return dataclasses.replace(
        batch,
        obs=_team_obs(team, batch.obs, g, out_of_play),
        next_obs=_team_obs(team, batch.next_obs, g, out_of_play),
    )


def _team_obs(team: Team, obs: Any, generator: Any, out_of_play: float) -> Any:
    """Random team observations [B, team_obs_dim] made valid: padding and rows out of play zeroed, the mask
    1.0 / 0.0."""
    # lazy: torch, which the driver and the commands that never train do not import
    import torch

    rows, _ = split_team_obs(team, obs)
    own = (torch.arange(team.obs_dim) < torch.tensor(team.obs_dims).unsqueeze(-1)).float()  # [n, obs_dim]
    in_play = (torch.rand(obs.shape[0], team.n_agents, generator=generator) >= out_of_play).float()
    rows = rows * own * in_play.unsqueeze(-1)
    return torch.cat([rows.flatten(-2), in_play], dim=-1)
