"""The leaderboard's statistics: pure functions over documented score arrays (as rliable's metrics.py).

The array every function here takes is a **score matrix** of shape ``(runs, tasks)`` for one agent: row ``i``
is one seed, column ``j`` one task, and ``NaN`` marks a missing run (a ragged grid). Nothing here reads a
store, knows an agent's name or prints; the leaderboard builds the matrices and renders the results.

Conventions, all as in rliable (Agarwal et al. 2021, "Deep RL at the edge of the statistical precipice"):

- ``aggregate_mean``: mean over tasks of the per-task mean over runs (every task weighs the same);
- ``aggregate_median``: median over tasks of the per-task mean over runs;
- ``aggregate_iqm``: interquartile mean (25% trimmed mean, ``scipy.stats.trim_mean``) of all run scores;
- ``optimality_gap``: ``gamma`` minus the mean of ``min(score, gamma)`` over all run scores (lower is better);
- intervals (`batch_intervals`): the **stratified bootstrap** (each task's runs resampled independently,
  with replacement, as ``scipy.stats.bootstrap`` does with one sample per task; a task with a single run is
  held fixed) with percentile, basic or BCa intervals, or the statistic's normal-theory ``t`` interval. The
  leaderboard uses one method per statistic (`DEFAULT_INTERVALS`), chosen by the coverage
  `benchmarks/coverage.py` measures on simulated matrices (`COVERAGE`), and withholds the interval
  (``Estimate.supported`` False) at seeds and tasks where that coverage is below `MIN_COVERAGE`;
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
import scipy.special
import scipy.stats
from numpy.typing import NDArray

Array = NDArray[np.float64]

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


# --- intervals ------------------------------------------------------------------------------------

#: The interval methods: the stratified bootstrap's ``percentile``, ``basic`` (reverse percentile) and
#: ``bca`` (bias-corrected and accelerated, scipy's multi-sample form) intervals, and ``t``, the statistic's
#: normal-theory interval: Welch-Satterthwaite t over the per-task means (mean, optimality gap), the
#: Tukey-McLaughlin trimmed-mean t (IQM), DeLong's variance with a normal quantile (probability of
#: improvement); the median of task means has none.
INTERVAL_METHODS = ("percentile", "basic", "bca", "t")

#: The statistics that have an interval: `AGGREGATES` and ``poi`` (`probability_of_improvement`).
INTERVAL_STATISTICS = (*AGGREGATES, "poi")


@dataclass(frozen=True)
class Estimate:
    """A point estimate and its 95% interval (NaN when undefined). ``supported`` is False where the
    measured coverage of the interval's method at this many seeds and tasks is below `MIN_COVERAGE`: the
    bounds are then NaN and a reader is told so, not shown a narrow interval."""

    value: float
    low: float
    high: float
    supported: bool = True


def _statistic(name: str, gamma: float) -> Callable[[list[Array]], Array]:
    """The batched form of one of `INTERVAL_STATISTICS` over a list of samples of shape ``(..., n_j)``: one
    per task, or for ``poi`` two per task (the agent's, then its baseline's)."""

    def per_task_means(cols: list[Array]) -> Array:
        return np.stack([c.mean(axis=-1) for c in cols], axis=-1)

    def all_runs(cols: list[Array]) -> Array:
        return np.concatenate(cols, axis=-1)

    def poi(cols: list[Array]) -> Array:
        pairs = range(0, len(cols), 2)
        return np.mean([_pairwise_improvement(cols[k], cols[k + 1]) for k in pairs], axis=0)

    funcs: dict[str, Callable[[list[Array]], Array]] = {
        "mean": lambda c: per_task_means(c).mean(axis=-1),
        "median": lambda c: np.median(per_task_means(c), axis=-1),
        "iqm": lambda c: scipy.stats.trim_mean(all_runs(c), 0.25, axis=-1),
        "optimality_gap": lambda c: gamma - np.minimum(all_runs(c), gamma).mean(axis=-1),
        "poi": poi,
    }
    return funcs[name]


def _pairwise_improvement(x: Array, y: Array) -> Array:
    """``P(X > Y) + P(X = Y) / 2`` over all pairs, batched: x ``(..., n)``, y ``(..., m)``."""
    diff = x[..., :, None] - y[..., None, :]
    return (diff > 0).mean(axis=(-2, -1)) + 0.5 * (diff == 0).mean(axis=(-2, -1))


def _quantile_sorted(sorted_b: Array, q: Array) -> Array:
    """Linear-interpolation quantiles (numpy's default) of sorted ``(..., B)`` rows at per-row levels q."""
    b = sorted_b.shape[-1]
    pos = np.clip(np.nan_to_num(q, nan=0.5), 0.0, 1.0) * (b - 1)
    lo = np.floor(pos).astype(np.intp)
    hi = np.minimum(lo + 1, b - 1)
    frac = pos - lo
    take = lambda i: np.take_along_axis(sorted_b, i[..., None], axis=-1)[..., 0]  # noqa: E731
    out = take(lo) * (1 - frac) + take(hi) * frac
    return np.where(np.isfinite(q), out, np.nan)


def _bca_levels(
    samples: list[Array], statistic: Callable[[list[Array]], Array], point: Array, boot: Array, alpha: float
) -> tuple[Array, Array]:
    """BCa's two percentile levels, as scipy.stats.bootstrap computes them for several samples: the bias
    correction from the share of resamples below the point (ties count half), the acceleration from each
    sample's jackknife (leave one run out of that sample, the others whole)."""
    below = ((boot < point[..., None]).mean(axis=-1) + (boot <= point[..., None]).mean(axis=-1)) / 2
    z0 = scipy.special.ndtri(below)
    nums, dens = np.zeros(point.shape), np.zeros(point.shape)
    for j, s in enumerate(samples):
        n = s.shape[-1]
        if n < 2:
            continue
        keep = np.array([[i for i in range(n) if i != k] for k in range(n)])  # (n, n - 1)
        jack = [np.expand_dims(c, -2) for c in samples]
        jack[j] = s[..., keep]
        width = max(c.shape[-2] for c in jack)
        theta = statistic([np.broadcast_to(c, (*c.shape[:-2], width, c.shape[-1])) for c in jack])
        u = (n - 1) * (theta.mean(axis=-1, keepdims=True) - theta)
        nums += (u**3).sum(axis=-1) / n**3
        dens += (u**2).sum(axis=-1) / n**2
    with np.errstate(divide="ignore", invalid="ignore"):
        a = np.where(dens > 0, nums / (6 * dens**1.5), 0.0)
    z = scipy.special.ndtri(np.array([alpha / 2, 1 - alpha / 2]))
    with np.errstate(divide="ignore", invalid="ignore"):
        levels = [scipy.special.ndtr(z0 + (z0 + zk) / (1 - a * (z0 + zk))) for zk in z]
    return levels[0], levels[1]


def _welch_t(cols: list[Array], point: Array, alpha: float) -> tuple[Array, Array]:
    """Point +- t * SE of a mean of per-task means: SE^2 = sum_j s_j^2 / (T^2 n_j), Welch-Satterthwaite df.
    NaN where a task has fewer than two runs (its variance is unknown)."""
    if any(c.shape[-1] < 2 for c in cols):
        return np.full(point.shape, np.nan), np.full(point.shape, np.nan)
    t = len(cols)
    v = np.stack([c.var(axis=-1, ddof=1) / (t**2 * c.shape[-1]) for c in cols], axis=-1)
    dof = np.array([c.shape[-1] - 1 for c in cols], dtype=float)
    total = v.sum(axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        df = total**2 / (v**2 / dof).sum(axis=-1)
    half = np.where(total > 0, scipy.stats.t.ppf(1 - alpha / 2, df) * np.sqrt(total), 0.0)
    return point - half, point + half


def _trimmed_t(cols: list[Array], point: Array, alpha: float) -> tuple[Array, Array]:
    """Tukey-McLaughlin interval of the 25% trimmed mean of all runs: SE from the winsorized variance,
    ``SE^2 = (N - 1) s_w^2 / (h (h - 1))`` with h = N - 2g kept values, t with h - 1 df (Wilcox, 2012)."""
    x = np.sort(np.concatenate(cols, axis=-1), axis=-1)
    n = x.shape[-1]
    g = int(0.25 * n)  # as scipy.stats.trim_mean cuts
    h = n - 2 * g
    if h < 2:
        return np.full(point.shape, np.nan), np.full(point.shape, np.nan)
    w = np.clip(x, x[..., g : g + 1], x[..., n - g - 1 : n - g])
    se = np.sqrt((n - 1) * w.var(axis=-1, ddof=1) / (h * (h - 1)))
    half = scipy.stats.t.ppf(1 - alpha / 2, h - 1) * se
    return point - half, point + half


def _delong(cols: list[Array], point: Array, alpha: float) -> tuple[Array, Array]:
    """Point +- z * SE of the mean over tasks of P(X > Y) + P(X = Y) / 2, each task's variance DeLong's
    (the placements' variances over n and m), clipped to [0, 1]. NaN where a side has fewer than two runs."""
    var = np.zeros(point.shape)
    tasks = len(cols) // 2
    for k in range(tasks):
        x, y = cols[2 * k], cols[2 * k + 1]
        if x.shape[-1] < 2 or y.shape[-1] < 2:
            return np.full(point.shape, np.nan), np.full(point.shape, np.nan)
        diff = x[..., :, None] - y[..., None, :]
        psi = (diff > 0) + 0.5 * (diff == 0)
        var += psi.mean(axis=-1).var(axis=-1, ddof=1) / x.shape[-1]
        var += psi.mean(axis=-2).var(axis=-1, ddof=1) / y.shape[-1]
    half = scipy.special.ndtri(1 - alpha / 2) * np.sqrt(var) / tasks
    return np.clip(point - half, 0.0, 1.0), np.clip(point + half, 0.0, 1.0)


def batch_intervals(
    samples: Sequence[Array],
    statistic: str,
    methods: Sequence[str],
    *,
    rng: np.random.Generator,
    resamples: int,
    gamma: float = 1.0,
    confidence: float = CONFIDENCE,
) -> tuple[Array, dict[str, tuple[Array, Array]]]:
    """The point estimate and each method's interval of one of `INTERVAL_STATISTICS`, for a batch.

    `samples`: one array of shape ``(*batch, n_j)`` per task (``poi``: the agent's then its baseline's per
    task), every batch entry an independent score matrix; each sample is resampled on its own (the
    stratified bootstrap), one of a single run is held fixed. The bootstrap methods share one set of
    resamples. Returns ``(point, {method: (low, high)})``, each of shape ``batch``. The leaderboard calls it
    with an empty batch, `benchmarks/coverage.py` with thousands of simulated matrices.
    """
    unknown = [m for m in methods if m not in INTERVAL_METHODS] + (
        [statistic] if statistic not in INTERVAL_STATISTICS else []
    )
    if unknown or ("t" in methods and statistic == "median"):
        raise ValueError(f"no interval {unknown or 't'} for {statistic!r}; methods: {INTERVAL_METHODS}")
    cols = [np.asarray(s, dtype=float) for s in samples]
    func = _statistic(statistic, gamma)
    point = np.asarray(func(cols), dtype=float)
    alpha = 1 - confidence
    out: dict[str, tuple[Array, Array]] = {}
    boot_methods = [m for m in methods if m != "t"]
    if boot_methods:
        if all(c.shape[-1] < 2 for c in cols):
            nan = np.full(point.shape, np.nan)
            out |= {m: (nan, nan) for m in boot_methods}
        else:
            resampled = []
            for c in cols:
                idx = rng.integers(0, c.shape[-1], size=(*c.shape[:-1], resamples, c.shape[-1]))
                resampled.append(
                    np.take_along_axis(c[..., None, :], idx, axis=-1)
                    if c.shape[-1] > 1
                    else np.broadcast_to(c[..., None, :], idx.shape)
                )
            boot = np.sort(func(resampled), axis=-1)
            for m in boot_methods:
                if m == "bca":
                    q_lo, q_hi = _bca_levels(cols, func, point, boot, alpha)
                else:
                    q_lo, q_hi = np.full(point.shape, alpha / 2), np.full(point.shape, 1 - alpha / 2)
                lo, hi = _quantile_sorted(boot, q_lo), _quantile_sorted(boot, q_hi)
                out[m] = (2 * point - hi, 2 * point - lo) if m == "basic" else (lo, hi)
    if "t" in methods:
        if statistic == "mean":
            out["t"] = _welch_t(cols, point, alpha)
        elif statistic == "optimality_gap":
            low, high = _welch_t([gamma - np.minimum(c, gamma) for c in cols], point, alpha)
            out["t"] = (low, high)
        elif statistic == "iqm":
            out["t"] = _trimmed_t(cols, point, alpha)
        else:
            out["t"] = _delong(cols, point, alpha)
    return point, out


# --- the measured coverage, and the leaderboard's choice of method ----------------------------------

#: Below this measured coverage of a nominal 95% interval the leaderboard prints no interval.
MIN_COVERAGE = 0.93

#: Bootstrap resamples of the leaderboard's intervals: rliable's 50,000. A percentile endpoint's Monte-Carlo
#: standard deviation is about 2.7 sigma* / sqrt(B) for a bootstrap distribution of spread sigma*; at 50,000
#: that is 0.012 sigma*, below the 0.005 half-unit of the two decimals the tables print an interval with for
#: any sigma* < 0.4 (the normalized scale's widest), which 2,000 (0.06 sigma*) was not.
BOOTSTRAP_RESAMPLES = 50_000

#: The grid `benchmarks/coverage.py` measures: seeds per task and tasks of a score matrix.
COVERAGE_SEEDS = (3, 5, 10)
COVERAGE_TASKS = (1, 3, 12)


#: The leaderboard's interval method per statistic and its measured coverage: for each (seeds, tasks) of the
#: grid, the lowest coverage of a nominal 95% interval over the three score distributions
#: `benchmarks/coverage.py` simulates (its table, method choice and command: benchmarks/results/coverage.md).
DEFAULT_INTERVALS: dict[str, str] = {
    "iqm": "t",
    "median": "percentile",
    "mean": "t",
    "optimality_gap": "t",
    "poi": "t",
}
COVERAGE: dict[str, dict[tuple[int, int], float]] = {
    "iqm": {
        (3, 1): 0.786,
        (3, 3): 0.942,
        (3, 12): 0.926,
        (5, 1): 0.666,
        (5, 3): 0.94,
        (5, 12): 0.94,
        (10, 1): 0.81,
        (10, 3): 0.946,
        (10, 12): 0.932,
    },
    "median": {
        (3, 1): 0.692,
        (3, 3): 0.724,
        (3, 12): 0.866,
        (5, 1): 0.818,
        (5, 3): 0.824,
        (5, 12): 0.936,
        (10, 1): 0.864,
        (10, 3): 0.902,
        (10, 12): 0.946,
    },
    "mean": {
        (3, 1): 0.76,
        (3, 3): 0.94,
        (3, 12): 0.948,
        (5, 1): 0.916,
        (5, 3): 0.928,
        (5, 12): 0.938,
        (10, 1): 0.916,
        (10, 3): 0.948,
        (10, 12): 0.926,
    },
    "optimality_gap": {
        (3, 1): 0.76,
        (3, 3): 0.95,
        (3, 12): 0.95,
        (5, 1): 0.916,
        (5, 3): 0.928,
        (5, 12): 0.938,
        (10, 1): 0.916,
        (10, 3): 0.948,
        (10, 12): 0.934,
    },
    "poi": {
        (3, 1): 0.756,
        (3, 3): 0.88,
        (3, 12): 0.938,
        (5, 1): 0.85,
        (5, 3): 0.928,
        (5, 12): 0.942,
        (10, 1): 0.896,
        (10, 3): 0.94,
        (10, 12): 0.938,
    },
}


def interval_supported(statistic: str, seeds: int, tasks: int) -> bool:
    """Whether `DEFAULT_INTERVALS`' method covers at `MIN_COVERAGE` or more at this many seeds (the fewest of
    any task) and tasks: measured at the largest grid seed count not above `seeds` (fewer than the grid's
    least: no) and at the grid task counts bracketing `tasks` (both must cover; above the grid: its largest).
    """
    grid = COVERAGE[statistic]
    below = [n for n in COVERAGE_SEEDS if n <= seeds]
    if not below or tasks < 1:
        return False
    if tasks >= COVERAGE_TASKS[-1]:
        near = [COVERAGE_TASKS[-1]]
    else:
        lower = max(t for t in COVERAGE_TASKS if t <= tasks)
        near = [lower] if lower == tasks else [lower, min(t for t in COVERAGE_TASKS if t > tasks)]
    return all(grid[below[-1], t] >= MIN_COVERAGE for t in near)


def _estimate(
    statistic: str, samples: list[Array], tasks: int, point: float, seed: int, resamples: int, gamma: float
) -> Estimate:
    """`point` with the default method's interval, NaN bounds without one (nothing to resample), and
    ``supported=False`` where the measured coverage at these seeds and tasks is too low."""
    if not np.isfinite(point) or not samples or all(s.size < 2 for s in samples):
        return Estimate(point, float("nan"), float("nan"))
    if not interval_supported(statistic, min(s.size for s in samples), tasks):
        return Estimate(point, float("nan"), float("nan"), supported=False)
    method = DEFAULT_INTERVALS[statistic]
    _, ints = batch_intervals(
        samples, statistic, [method], rng=np.random.default_rng(seed), resamples=resamples, gamma=gamma
    )
    low, high = ints[method]
    return Estimate(point, float(low), float(high))


def aggregate_intervals(
    scores: Array, *, seed: int = 0, resamples: int = BOOTSTRAP_RESAMPLES, gamma: float = 1.0
) -> dict[str, Estimate]:
    """Each of `AGGREGATES` of a normalized score matrix with its 95% interval by `DEFAULT_INTERVALS`."""
    cols = _columns(scores)
    out = {}
    for name, func in AGGREGATES.items():
        point = func(scores) if name != "optimality_gap" else optimality_gap(scores, gamma)
        out[name] = _estimate(name, cols, len(cols), point, seed, resamples, gamma)
    return out


def probability_of_improvement(
    x: Array, y: Array, *, seed: int = 0, resamples: int = BOOTSTRAP_RESAMPLES
) -> Estimate:
    """P(a run of agent X beats a run of agent Y on a task), averaged over tasks, with its interval.

    `x` and `y` are ``(runs, tasks)`` matrices over the same task columns; tasks missing from either are
    left out. The interval (`DEFAULT_INTERVALS`) resamples each agent's runs of each task independently
    (rliable's stratified independent bootstrap) or, for ``t``, adds DeLong's per-task variances.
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
    point = float(_statistic("poi", 1.0)(samples))
    return _estimate("poi", samples, len(pairs), point, seed, resamples, 1.0)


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
