"""Fingerprints of what agents compute, to show that a speed change left the numbers alone, bitwise.

    python benchmarks/update_hash.py [SPEC ...] > new.txt
    git worktree add /tmp/old REV && (cd /tmp/old && PYTHONPATH=.:agents:tasks python \\
        /path/to/benchmarks/update_hash.py) > old.txt && diff old.txt new.txt

For each spec, once as one seed and once as three batched seeds (where the algorithm batches seeds; td7 does
not): 30 updates on fixed random batches, an exploring and a greedy `act` after each, then every network
weight; one SHA-1 over the metrics, the actions and the weights. An algorithm that learns a team (matd3,
masac, itd3, isac) is fingerprinted on each of `TEAMS`, on `viac_bench.testing.random_batch`'s team
observations (padding zeroed, about one agent row in ten out of play). Equal lines mean equal numbers to
the last bit (on the same machine and torch build: other CPUs may pick other kernels). The script imports
whatever `viac_bench` and `viac_bench_agents` are first on the path, so the same file fingerprints an older
checkout.

td7 clips every bootstrap to [0, 0] until its first target update (250 updates), so 30 updates at its
defaults fingerprint no operator's target (`td7` and `td7+pg` print the same line); fingerprint it with the
clip opened early: `update_hash.py td7:target_update_every=10 td7:target_update_every=10+expectile
td7:target_update_every=10+bon:n=8 td7:target_update_every=10+pg`.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib

import numpy as np
import torch

from viac_bench.contracts import Batch
from viac_bench.core import agentspec
from viac_bench.envs.multiagent import Team, team_act_dim, team_obs_dim
from viac_bench.testing import random_batch

DEFAULT = [
    "td3",
    "sac",
    "td3+expectile",
    "td3+pg",
    "sac+pg:k=2",
    # rank spelled out: the lines compute what they did when bf16 was bon's default, so fingerprints
    # compare across that change
    "td3+bon:n=8,rank=bf16",
    "sac+bon:n=8,rank=bf16",
    "td3+bon:n=64,rank=bf16",  # 64 x 64 candidate rows: the fused evaluation (kernels.fused_mlp)
    "sac+bon:n=64,rank=fp32",
    "td3+bon:n=64,rank=fp32",
    "td3:precision=bf16",
    "sac:precision=bf16+pg",
    # the team learners, each on every team of TEAMS
    "matd3",
    "matd3+bon:n=8",
    "masac+pg",
    "itd3",
    "itd3+pg",
    "itd3:share=false+bon:n=8",
    "isac",
    "isac+pg",
    "isac:share=false+expectile",
]

#: The teams a team learner is fingerprinted on: one of equal agents (share defaults to true) and one whose
#: agents differ in size (padding, each agent's own action entries; share defaults to false).
TEAMS = {
    "equal": Team(("a", "b", "c"), (4, 4, 4), (2, 2, 2), "mean"),
    "unequal": Team(("speaker", "listener"), (3, 11), (3, 5), "sum"),
}


def fingerprint(
    spec: str,
    seeds: int | list[int],
    updates: int = 30,
    obs_dim: int = 17,
    act_dim: int = 6,
    team: Team | None = None,
) -> str:
    """The fingerprint of `spec` (the module docstring); with `team`, on that team's `TeamEnv` arrays (whose
    sizes replace `obs_dim` and `act_dim`)."""
    n = 1 if isinstance(seeds, int) else len(seeds)
    gen = torch.Generator().manual_seed(0)
    if team is not None:
        obs_dim, act_dim = team_obs_dim(team), team_act_dim(team)
    agent = agentspec.parse(spec).build(
        obs_dim, act_dim, seeds, None, **({} if team is None else {"team": team})
    )
    h = hashlib.sha1()
    for i in range(updates):
        b = random_batch(obs_dim, act_dim, 64, gen, team)
        if n > 1:  # the same transitions for every seed, on the seed axis
            b = Batch(**{f.name: torch.stack([getattr(b, f.name)] * n) for f in dataclasses.fields(b)})
        h.update(repr(sorted(agent.update(b).items())).encode())
        if team is None:
            obs = np.random.default_rng(i).standard_normal((obs_dim,) if n == 1 else (n, obs_dim))
        else:  # team observations as TeamEnv makes them, one per seed
            rows = random_batch(obs_dim, act_dim, n, torch.Generator().manual_seed(i), team).obs.numpy()
            obs = rows[0] if n == 1 else rows
        h.update(agent.act(obs.astype(np.float32), True).tobytes())
        h.update(agent.act(obs.astype(np.float32), False).tobytes())
    for net in agent.state_dict()["nets"].values():
        for t in net.values():
            h.update(t.numpy().tobytes())
    return h.hexdigest()[:16]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("specs", nargs="*", default=DEFAULT)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    for spec in args.specs:
        parsed = agentspec.parse(spec)
        batched = parsed.supports_seed_axis  # td7 trains each seed alone
        teams: dict[str, Team | None] = dict(TEAMS) if parsed.learns_team else {"": None}
        for name, team in teams.items():
            label = f"{spec} team={name}" if team is not None else spec
            for seeds in (0, [0, 1, 2]) if batched else (0,):
                print(f"{label:40s} seeds={seeds!s:10s} {fingerprint(spec, seeds, team=team)}")


if __name__ == "__main__":
    main()
