"""The leaderboard's statistics: pure functions over documented score arrays (as rliable's metrics.py).

The array every function here takes is a **score matrix** of shape ``(runs, tasks)`` for one agent: row ``i``
is one seed, column ``j`` one task, and ``NaN`` marks a missing run (a ragged grid). Nothing here reads a
store, knows an agent's name or prints; the leaderboard builds the matrices and renders the results.

Conventions, all as in rliable (Agarwal et al. 2021, "Deep RL at the edge of the statistical precipice"):

- ``aggregate_mean``: mean over tasks of the per-task mean over runs (every task weighs the same);
- ``aggregate_median``: median over tasks of the per-task mean over runs;
- ``aggregate_iqm``: interquartile mean (25% trimmed mean, ``scipy.stats.trim_mean``) of all run scores;
- ``optimality_gap``: ``gamma`` minus the mean of ``min(score, gamma)`` over all run scores (lower is better);
- intervals: percentile intervals of the **stratified bootstrap** (each task's runs resampled independently,
  with replacement), computed by ``scipy.stats.bootstrap`` with one sample per task: scipy resamples each
  sample on its own, which is exactly stratification by task. A task with a single run is held fixed (its
  only resample is itself);
- ``probability_of_improvement``: per task, ``P(X > Y) + P(X = Y) / 2`` over all pairs of runs (the
  Mann-Whitney U statistic divided by ``n_x * n_y``), averaged over the tasks both agents ran.

Significance per cell is Welch's t-test (``scipy.stats.ttest_ind(equal_var=False)``), its p-values adjusted
over the family of tests a table makes: ``holm`` (Holm-Bonferroni, controls the family-wise error rate) or
``benjamini_hochberg`` (controls the false-discovery rate). A NaN p-value (a test that could not be made) is
no member of the family and stays NaN.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import scipy.stats
from numpy.typing import NDArray

Array = NDArray[np.float64]

#: Bootstrap resamples for every interval; rliable's default is 50,000, but 2,000 percentile resamples give
#: 95% bounds stable to about the third digit on the table sizes a leaderboard has, in well under a second.
BOOTSTRAP_RESAMPLES = 2000
CONFIDENCE = 0.95
#: The default significance level and multiple-comparison correction of the leaderboard's tests.
ALPHA = 0.05
CORRECTION = "holm"


def _columns(scores: Array) -> list[Array]:
    """The finite run scores of each task (column) that has any."""
    scores = np.asarray(scores, dtype=float)
    if scores.ndim != 2:
        raise ValueError(f"a score matrix has shape (runs, tasks), got shape {scores.shape}")
    cols = [scores[:, j][np.isfinite(scores[:, j])] for j in range(scores.shape[1])]
    return [c for c in cols if c.size]


# --- per-cell statistics --------------------------------------------------------------------------


@dataclass(frozen=True)
class MeanSem:
    """Mean and standard error of the mean (ddof=1) of the finite values; ``sem`` is NaN when n < 2."""

    mean: float
    sem: float
    n: int


def mean_sem(values: Sequence[float] | Array) -> MeanSem:
    x = np.asarray(values, dtype=float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return MeanSem(float("nan"), float("nan"), 0)
    sem = float(np.std(x, ddof=1) / np.sqrt(x.size)) if x.size > 1 else float("nan")
    return MeanSem(float(np.mean(x)), sem, int(x.size))


@dataclass(frozen=True)
class Welch:
    """Welch's unequal-variances t-test of two samples; NaN when either has fewer than two values."""

    t: float
    p: float


def welch_test(x: Sequence[float] | Array, y: Sequence[float] | Array) -> Welch:
    a, b = (np.asarray(v, dtype=float) for v in (x, y))
    a, b = a[np.isfinite(a)], b[np.isfinite(b)]
    if a.size < 2 or b.size < 2:
        return Welch(float("nan"), float("nan"))
    if np.ptp(a) == 0 and np.ptp(b) == 0:
        # Both samples constant: scipy returns NaN (0/0). Equal constants do not differ; unequal ones
        # differ with certainty, which is what a variance shrinking to zero tends to.
        return Welch(0.0, 1.0) if a[0] == b[0] else Welch(float(np.sign(a[0] - b[0]) * np.inf), 0.0)
    with warnings.catch_warnings():
        # One constant sample (all seeds at a success rate of 1) is fine for Welch's test, but scipy warns
        # about "catastrophic cancellation" in its variance; the statistic is still exact.
        warnings.filterwarnings("ignore", "Precision loss occurred", RuntimeWarning)
        res = scipy.stats.ttest_ind(a, b, equal_var=False)
    return Welch(float(res.statistic), float(res.pvalue))


# --- multiple comparisons -------------------------------------------------------------------------

#: The corrections `adjust_pvalues` knows: the name a caller (the leaderboard's ``--correction``) passes.
CORRECTIONS = ("holm", "bh", "none")


def _family(pvalues: Sequence[float] | Array) -> tuple[Array, NDArray[np.intp]]:
    """The p-values as an array and the indices of its finite members (the family), in ascending p."""
    p = np.asarray(pvalues, dtype=float)
    if p.ndim != 1:
        raise ValueError(f"p-values are one vector, got shape {p.shape}")
    finite = np.flatnonzero(np.isfinite(p))
    if ((p[finite] < 0) | (p[finite] > 1)).any():
        raise ValueError("p-values lie in [0, 1]")
    return p, finite[np.argsort(p[finite], kind="stable")]


def holm(pvalues: Sequence[float] | Array) -> Array:
    """Holm-Bonferroni adjusted p-values: the i-th smallest of m is ``max_{k<=i} min(1, (m - k + 1) p_(k))``.

    Rejecting where the adjusted p is below alpha is Holm's step-down procedure, which keeps the
    probability of any false rejection in the family at most alpha under any dependence between the tests.
    NaN entries are left out of the family (m counts the finite ones) and stay NaN.
    """
    p, order = _family(pvalues)
    out = np.full(p.shape, np.nan)
    m = order.size
    if m:
        scaled = (m - np.arange(m)) * p[order]
        out[order] = np.minimum(np.maximum.accumulate(scaled), 1.0)
    return out


def benjamini_hochberg(pvalues: Sequence[float] | Array) -> Array:
    """Benjamini-Hochberg adjusted p-values (q-values): the i-th smallest of m is
    ``min_{k >= i} min(1, m p_(k) / k)``, as ``scipy.stats.false_discovery_control(method='bh')``.

    Rejecting below alpha keeps the expected share of false rejections among the rejections at most alpha
    (for independent or positively dependent tests). NaN entries are left out of the family and stay NaN.
    """
    p, order = _family(pvalues)
    out = np.full(p.shape, np.nan)
    m = order.size
    if m:
        scaled = m * p[order] / np.arange(1, m + 1)
        out[order] = np.minimum(np.minimum.accumulate(scaled[::-1])[::-1], 1.0)
    return out


def adjust_pvalues(pvalues: Sequence[float] | Array, correction: str) -> Array:
    """`holm`, `benjamini_hochberg` or (``"none"``) the p-values unchanged, by name (`CORRECTIONS`)."""
    if correction == "holm":
        return holm(pvalues)
    if correction == "bh":
        return benjamini_hochberg(pvalues)
    if correction == "none":
        return _family(pvalues)[0].copy()
    raise ValueError(f"unknown correction {correction!r}; valid: {', '.join(CORRECTIONS)}")


# --- normalization --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Affine:
    """The map ``(score - low) / (high - low)`` of one task; ``source`` says where low and high come from."""

    low: float
    high: float
    source: str

    def __call__(self, scores: Array | float) -> Array:
        if not self.high > self.low:
            return np.full_like(np.asarray(scores, dtype=float), np.nan)
        return (np.asarray(scores, dtype=float) - self.low) / (self.high - self.low)


def minmax_normalizers(finals: Mapping[str, Array]) -> list[Affine]:
    """The paper's normalization: per task, min and max over every agent's and seed's final score.

    `finals` maps each agent to its ``(runs, tasks)`` final-score matrix, all with the same task columns. A
    task whose scores are all equal has no range: its map gives NaN (the leaderboard says so).
    """
    mats = list(finals.values())
    if not mats:
        return []
    tasks = mats[0].shape[1]
    out = []
    for j in range(tasks):
        col = np.concatenate([m[:, j] for m in mats])
        col = col[np.isfinite(col)]
        lo, hi = (float(col.min()), float(col.max())) if col.size else (np.nan, np.nan)
        out.append(Affine(lo, hi, "min-max over all agents' and seeds' final scores"))
    return out


def normalize(scores: Array, maps: Sequence[Affine]) -> Array:
    """Apply one task's map to each column of a ``(runs, tasks)`` (or ``(..., tasks)``) array."""
    scores = np.asarray(scores, dtype=float)
    if scores.shape[-1] != len(maps):
        raise ValueError(f"{scores.shape[-1]} task columns but {len(maps)} normalizers")
    return np.stack([m(scores[..., j]) for j, m in enumerate(maps)], axis=-1)


# --- aggregates over a score matrix ---------------------------------------------------------------


def aggregate_mean(scores: Array) -> float:
    cols = _columns(scores)
    return float(np.mean([c.mean() for c in cols])) if cols else float("nan")


def aggregate_median(scores: Array) -> float:
    cols = _columns(scores)
    return float(np.median([c.mean() for c in cols])) if cols else float("nan")


def aggregate_iqm(scores: Array) -> float:
    cols = _columns(scores)
    return float(scipy.stats.trim_mean(np.concatenate(cols), 0.25)) if cols else float("nan")


def optimality_gap(scores: Array, gamma: float = 1.0) -> float:
    cols = _columns(scores)
    return float(gamma - np.mean(np.minimum(np.concatenate(cols), gamma))) if cols else float("nan")


#: The robust aggregates of the leaderboard's table 3, in its column order.
AGGREGATES: dict[str, Callable[[Array], float]] = {
    "iqm": aggregate_iqm,
    "median": aggregate_median,
    "mean": aggregate_mean,
    "optimality_gap": optimality_gap,
}


def task_averaged(scores: Array) -> MeanSem:
    """Mean over tasks per run, then mean +- SEM over runs: the paper's normalized score.

    Only runs (rows) that have every task are used, so a missing seed never changes which tasks a mean is
    over; ``n`` says how many rows were complete (the caller reports the rest).
    """
    scores = np.asarray(scores, dtype=float)
    complete = np.all(np.isfinite(scores), axis=1)
    return mean_sem(scores[complete].mean(axis=1) if complete.any() else np.array([]))


# --- stratified bootstrap -------------------------------------------------------------------------


@dataclass(frozen=True)
class Estimate:
    """A point estimate and its 95% stratified-bootstrap percentile interval (NaN when undefined)."""

    value: float
    low: float
    high: float


def _bootstrap(
    samples: list[Array], statistic: Callable[[list[Array]], Array], point: float, seed: int, resamples: int
) -> Estimate:
    """Interval of `statistic` (list of samples, each ``(..., n_i)`` -> ``(...)``) with each sample resampled
    independently. Samples of one value are held fixed (scipy needs two or more to resample)."""
    free = [i for i, s in enumerate(samples) if s.size > 1]
    if not np.isfinite(point) or not free:
        return Estimate(point, float("nan"), float("nan"))

    def stat(*resampled: Array, axis: int = -1) -> Array:
        batch = resampled[0].shape[:-1]
        full = [np.broadcast_to(s, (*batch, s.size)) for s in samples]
        for i, r in zip(free, resampled, strict=True):
            full[i] = r
        return statistic(full)

    res = scipy.stats.bootstrap(
        [samples[i] for i in free],
        stat,
        n_resamples=resamples,
        vectorized=True,
        axis=-1,
        confidence_level=CONFIDENCE,
        method="percentile",
        rng=np.random.default_rng(seed),
    )
    ci = res.confidence_interval
    return Estimate(point, float(ci.low), float(ci.high))


def _vector_aggregate(name: str, gamma: float) -> Callable[[list[Array]], Array]:
    """The batched form of one of `AGGREGATES` over a list of per-task samples of shape ``(..., n_j)``."""

    def per_task_means(cols: list[Array]) -> Array:
        return np.stack([c.mean(axis=-1) for c in cols], axis=-1)

    def all_runs(cols: list[Array]) -> Array:
        return np.concatenate(cols, axis=-1)

    funcs: dict[str, Callable[[list[Array]], Array]] = {
        "mean": lambda c: per_task_means(c).mean(axis=-1),
        "median": lambda c: np.median(per_task_means(c), axis=-1),
        "iqm": lambda c: scipy.stats.trim_mean(all_runs(c), 0.25, axis=-1),
        "optimality_gap": lambda c: gamma - np.minimum(all_runs(c), gamma).mean(axis=-1),
    }
    return funcs[name]


def aggregate_intervals(
    scores: Array, *, seed: int = 0, resamples: int = BOOTSTRAP_RESAMPLES, gamma: float = 1.0
) -> dict[str, Estimate]:
    """Each of `AGGREGATES` of a normalized score matrix with its 95% stratified-bootstrap interval."""
    cols = _columns(scores)
    out = {}
    for name, func in AGGREGATES.items():
        point = func(scores) if name != "optimality_gap" else optimality_gap(scores, gamma)
        out[name] = _bootstrap(cols, _vector_aggregate(name, gamma), point, seed, resamples)
    return out


def _pairwise_improvement(x: Array, y: Array) -> Array:
    """``P(X > Y) + P(X = Y) / 2`` over all pairs, batched: x ``(..., n)``, y ``(..., m)``."""
    diff = x[..., :, None] - y[..., None, :]
    return (diff > 0).mean(axis=(-2, -1)) + 0.5 * (diff == 0).mean(axis=(-2, -1))


def probability_of_improvement(
    x: Array, y: Array, *, seed: int = 0, resamples: int = BOOTSTRAP_RESAMPLES
) -> Estimate:
    """P(a run of agent X beats a run of agent Y on a task), averaged over tasks, with its interval.

    `x` and `y` are ``(runs, tasks)`` matrices over the same task columns; tasks missing from either are
    left out. The interval resamples each agent's runs of each task independently (rliable's stratified
    independent bootstrap).
    """
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    pairs = []
    for j in range(x.shape[1]):
        a, b = x[:, j][np.isfinite(x[:, j])], y[:, j][np.isfinite(y[:, j])]
        if a.size and b.size:
            pairs.append((a, b))
    if not pairs:
        return Estimate(float("nan"), float("nan"), float("nan"))
    samples = [s for pair in pairs for s in pair]

    def statistic(s: list[Array]) -> Array:
        return np.mean([_pairwise_improvement(s[2 * k], s[2 * k + 1]) for k in range(len(pairs))], axis=0)

    point = float(statistic(samples))
    return _bootstrap(samples, statistic, point, seed, resamples)


# --- performance profiles and curves --------------------------------------------------------------


def performance_profile(scores: Array, taus: Array) -> Array:
    """For each threshold tau, the fraction of runs scoring above tau, averaged over tasks (rliable's
    run-score distribution; on a complete grid this is the fraction of all runs). Shape ``(len(taus),)``."""
    cols = _columns(scores)
    taus = np.asarray(taus, dtype=float)
    if not cols:
        return np.full(taus.shape, np.nan)
    return np.mean([(c[None, :] > taus[:, None]).mean(axis=1) for c in cols], axis=0)


def area_under_curve(steps: Sequence[float] | Array, values: Sequence[float] | Array) -> float:
    """Trapezoidal area under ``values(steps)`` divided by the span of steps: the curve's mean level, so a
    success curve's area lies in [0, 1]. A single point is its own value."""
    s, v = np.asarray(steps, dtype=float), np.asarray(values, dtype=float)
    if s.size == 0:
        return float("nan")
    if s.size == 1 or s[-1] == s[0]:
        return float(v[-1])
    return float(np.trapezoid(v, s) / (s[-1] - s[0]))


# --- time to a success level ------------------------------------------------------------------------


def first_reach(steps: Sequence[float] | Array, values: Sequence[float] | Array, level: float) -> float:
    """The first evaluation step whose value is at least `level` (a success rate of 9/10 reaches 0.9);
    NaN when no evaluation does. NaN values (unrecorded) never reach."""
    s, v = np.asarray(steps, dtype=float), np.asarray(values, dtype=float)
    if s.shape != v.shape:
        raise ValueError(f"steps {s.shape} and values {v.shape} differ in shape")
    hit = np.flatnonzero(np.isfinite(v) & (v >= level - 1e-12))
    return float(s[hit[0]]) if hit.size else float("nan")


@dataclass(frozen=True)
class Reach:
    """Time to a level over runs: mean +- SEM of the steps of the runs that reached it, and how many did.

    Runs that never reached the level are counted, never averaged in (their time is unknown, not the budget).
    """

    mean: float
    sem: float
    reached: int
    runs: int

    @property
    def not_reached(self) -> int:
        return self.runs - self.reached


def reach_summary(times: Sequence[float] | Array) -> Reach:
    """`times`: one `first_reach` per run (NaN: not reached)."""
    t = np.asarray(times, dtype=float)
    ms = mean_sem(t)
    return Reach(ms.mean, ms.sem, ms.n, int(t.size))
