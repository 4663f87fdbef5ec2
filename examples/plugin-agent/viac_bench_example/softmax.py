"""`softmax`: a softmax-weighted bootstrap over n sampled target-policy actions (a third party's operator).

For each next state s', draw n target-policy actions a_1..a_n (TD3: target actor plus clipped target noise;
SAC: samples of the current policy; DDPG: its target action and n - 1 perturbed copies), value each as
q_i = min_j Q'_j(s', a_i) (min over the twin target critics), and bootstrap from

    V(s') = sum_i w_i v_i,   w = softmax(beta * q)        (over the n candidates of each state)

where v_i = soft_value(q_i, log pi(a_i|s')) is the candidate's bootstrap value: q_i itself for TD3 and DDPG,
q_i - alpha * log pi(a_i|s') for SAC. The weights rank candidates by q, as bon's argmax does:

- beta = 0: the plain mean over candidates: for TD3 and SAC a Monte-Carlo estimate of the algorithm's own
  target; for DDPG the mean over its target action and the n - 1 perturbed copies;
- beta -> inf: the weights concentrate on the candidate with the largest q, and V(s') approaches best-of-n
  (`bon:n=N`, the paper's bon); `beta=inf` is exactly `bon` (its default fp32 argmax), SAC included.

In between it is a greedier target than the mean, but a smooth one: each candidate's weight grows with its
value instead of the maximum taking everything. On the same candidates it never exceeds bon's bootstrap (a
weighted mean is at most the max), so it cannot overestimate more than bon does (the softmax Bellman
operator, Song et al. 2019, applies the same weighting to discrete actions). beta has the units of 1/Q: the
differences that matter are those between candidate values of one state, so a task whose Q-values differ
by about 1 between nearby actions is near the mean at beta = 0.1 and near bon at beta = 10.

Only the target changes: the critic loss is the algorithm's own
(`viac_bench.learning.offpolicy.own_critic_loss`: the
agent's `own_critic_loss` where it offers one, td7's LAP Huber loss, else the mean squared TD error summed
over critics: td3, sac, ddpg), as for `none` and `bon`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from viac_bench.contracts import Batch, OperatorPlugin, ValueModel, check_range
from viac_bench.learning.offpolicy import StatelessOperator


@dataclass(frozen=True)
class SoftmaxConfig:
    n: int = 16
    """Candidate target-policy actions per next state."""
    beta: float = 1.0
    """Inverse temperature of the weights, in 1/Q units; 0 averages the candidates, inf takes the best."""

    def __post_init__(self) -> None:
        check_range("softmax", "n", self.n, 1)
        check_range("softmax", "beta", self.beta, 0.0)


def softmax_bootstrap(q: torch.Tensor, values: torch.Tensor, beta: float) -> torch.Tensor:
    """sum_i softmax(beta * q)_i values_i over the candidates (axis -2 of [.., n, B]) -> [.., B].

    beta = inf gives `values` at the argmax of q. `torch.softmax` subtracts the maximum first, so large
    Q-values and a large beta do not overflow.
    """
    if math.isinf(beta):
        return values.gather(-2, q.argmax(dim=-2, keepdim=True)).squeeze(-2)
    weights = torch.softmax(beta * q, dim=-2)
    return (weights * values).sum(dim=-2)


class Softmax(StatelessOperator):
    """Softmax-weighted bootstrap over n target-policy actions; the algorithm's own critic loss (the base's
    `setup` picks it). Stateless."""

    def __init__(self, config: SoftmaxConfig) -> None:
        self.config = config

    @torch.no_grad()
    def next_value(self, model: ValueModel, batch: Batch) -> torch.Tensor:
        s = batch.next_obs
        # Shapes are read from the right (an agent may put a seed axis in front): [.., n, B, A], [.., n, B]
        actions, logp = model.target_actions(s, self.config.n)
        q = model.target_q(s.unsqueeze(-3), actions).min(dim=0).values  # [.., n, B]: min over the critics
        return softmax_bootstrap(q, model.soft_value(q, logp), self.config.beta)


PLUGIN = OperatorPlugin(
    "softmax",
    SoftmaxConfig,
    Softmax,
    "softmax-weighted bootstrap over n target-policy actions (n=16, beta=1; example plugin)",
)
