"""The leaderboard's statistics on hand-made score matrices; each expected value is worked out in a comment"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.stats

from viac_bench.results import stats

NAN = float("nan")


def test_mean_and_sem_use_ddof_1_and_ignore_missing() -> None:
    # [1, 2, 3, NaN]: mean 2; sample std (ddof=1) = sqrt(((1-2)^2 + 0 + (3-2)^2) / 2) = 1; SEM = 1 / sqrt(3)
    ms = stats.mean_sem([1.0, 2.0, 3.0, NAN])
    assert (ms.mean, ms.n) == (2.0, 3)
    assert ms.sem == pytest.approx(1 / math.sqrt(3))
    one = stats.mean_sem([5.0])
    assert one.mean == 5.0 and math.isnan(one.sem) and one.n == 1
    assert stats.mean_sem([]).n == 0


def test_reference_normalization_is_the_fixed_affine_map() -> None:
    # Pendulum's reference: low -1200, high 0. -600 -> (−600 + 1200) / 1200 = 0.5; 0 -> 1; -1200 -> 0.
    # A success task: low 0, high 1, identity.
    maps = [stats.Affine(-1200.0, 0.0, "ref"), stats.Affine(0.0, 1.0, "success")]
    scores = np.array([[-600.0, 0.25], [0.0, 1.0], [-1200.0, NAN]])
    out = stats.normalize(scores, maps)
    np.testing.assert_allclose(out, [[0.5, 0.25], [1.0, 1.0], [0.0, NAN]])


def test_paper_normalization_is_min_max_over_all_agents_and_seeds() -> None:
    # Task 0: all final scores of A and B are {10, 20, 30, 50}: min 10, max 50, range 40.
    #   A's 20 -> 0.25, 30 -> 0.5; B's 10 -> 0, 50 -> 1.
    # Task 1: all scores equal (7): no range, NaN.
    a = np.array([[20.0, 7.0], [30.0, 7.0]])
    b = np.array([[10.0, 7.0], [50.0, NAN]])
    maps = stats.minmax_normalizers({"A": a, "B": b})
    assert (maps[0].low, maps[0].high) == (10.0, 50.0)
    np.testing.assert_allclose(stats.normalize(a, maps)[:, 0], [0.25, 0.5])
    np.testing.assert_allclose(stats.normalize(b, maps)[:, 0], [0.0, 1.0])
    assert np.isnan(stats.normalize(a, maps)[:, 1]).all()


def test_iqm_median_mean_and_optimality_gap_by_hand() -> None:
    # 4 runs x 2 tasks. Task 0: 0.1, 0.2, 0.3, 0.9 (mean 0.375); task 1: 0.5, 0.6, 0.7, 1.2 (mean 0.75).
    m = np.array([[0.1, 0.5], [0.2, 0.6], [0.3, 0.7], [0.9, 1.2]])
    # IQM: 8 scores sorted 0.1 0.2 0.3 0.5 0.6 0.7 0.9 1.2; trim 2 from each end: 0.3 0.5 0.6 0.7 = 0.525
    assert stats.aggregate_iqm(m) == pytest.approx(0.525)
    # mean of per-task means: (0.375 + 0.75) / 2 = 0.5625; median of two task means is the same
    assert stats.aggregate_mean(m) == pytest.approx(0.5625)
    assert stats.aggregate_median(m) == pytest.approx(0.5625)
    # optimality gap: 1 - mean(min(x, 1)) = 1 - (0.1+0.2+0.3+0.9+0.5+0.6+0.7+1.0) / 8 = 1 - 4.3/8 = 0.4625
    assert stats.optimality_gap(m) == pytest.approx(0.4625)


def test_ragged_matrix_weighs_each_task_equally_and_task_average_uses_complete_rows() -> None:
    # Task 0 has 3 runs (1, 2, 3: mean 2), task 1 has one (10). The mean of task means is (2 + 10) / 2 = 6,
    # not the pooled (1 + 2 + 3 + 10) / 4 = 4.
    m = np.array([[1.0, 10.0], [2.0, NAN], [3.0, NAN]])
    assert stats.aggregate_mean(m) == pytest.approx(6.0)
    # Only row 0 is complete: its task average (1 + 10) / 2 = 5.5, n = 1, no SEM.
    ta = stats.task_averaged(m)
    assert (ta.mean, ta.n) == (5.5, 1) and math.isnan(ta.sem)


def test_bootstrap_intervals_bracket_the_point_and_are_reproducible() -> None:
    rng = np.random.default_rng(3)
    cols = list(rng.random((3, 5)))  # 3 tasks of 5 runs
    methods = ["percentile", "basic", "bca"]
    for statistic in stats.AGGREGATES:
        first = stats.batch_intervals(cols, statistic, methods, rng=np.random.default_rng(1), resamples=500)
        again = stats.batch_intervals(cols, statistic, methods, rng=np.random.default_rng(1), resamples=500)
        assert first[0] == again[0] and first[1] == again[1]
        for low, high in first[1].values():
            assert low <= first[0] <= high
    # a constant matrix: every resample is the same, the interval collapses on the point
    flat = stats.batch_intervals([np.full(10, 0.4)] * 2, "iqm", methods + ["t"], rng=rng, resamples=200)[1]
    for low, high in flat.values():
        assert low == pytest.approx(0.4) and high == pytest.approx(0.4)
    # one run per task: nothing to resample, no interval
    single = stats.aggregate_intervals(np.array([[0.2, 0.4]]))["mean"]
    assert single.value == pytest.approx(0.3) and math.isnan(single.low) and single.supported


def test_the_bootstrap_intervals_are_scipys_stratified_ones() -> None:
    # the same intervals as scipy.stats.bootstrap with one sample per task, up to resampling noise
    rng = np.random.default_rng(5)
    cols = [rng.beta(2, 8, 5), rng.beta(2, 8, 4) + 0.2, rng.normal(0.5, 0.2, 6)]

    def iqm(*c: np.ndarray, axis: int = -1) -> np.ndarray:
        return scipy.stats.trim_mean(np.concatenate(c, axis=-1), 0.25, axis=-1)

    ours = stats.batch_intervals(cols, "iqm", ["percentile", "basic", "bca"], rng=rng, resamples=20000)[1]
    for method in ("percentile", "basic", "BCa"):
        ref = scipy.stats.bootstrap(cols, iqm, n_resamples=20000, method=method, rng=rng).confidence_interval
        np.testing.assert_allclose(ours[method.lower()], (ref.low, ref.high), atol=0.006)
    # the t interval of one task is the textbook one; of several, Welch-Satterthwaite
    one = stats.batch_intervals(cols[:1], "mean", ["t"], rng=rng, resamples=1)[1]["t"]
    ref_t = scipy.stats.t.interval(0.95, 4, loc=cols[0].mean(), scale=scipy.stats.sem(cols[0]))
    np.testing.assert_allclose(one, ref_t)
    with pytest.raises(ValueError, match="no interval"):
        stats.batch_intervals(cols, "median", ["t"], rng=rng, resamples=1)


def test_probability_of_improvement_is_mann_whitney_u_over_pairs() -> None:
    # task 0: X = 1, 2, 3 vs Y = 2, 2, 0. Pairs X > Y: 1>0; 2>0; 3>2,3>2,3>0 -> 5 wins; ties: 2=2 twice -> 2.
    #   (5 + 2/2) / 9 = 6/9 = 2/3. task 1: X all beat Y -> 1. Average: (2/3 + 1) / 2 = 5/6.
    x = np.array([[1.0, 5.0], [2.0, 6.0], [3.0, 7.0]])
    y = np.array([[2.0, 0.0], [2.0, 1.0], [0.0, 2.0]])
    est = stats.probability_of_improvement(x, y, resamples=300)
    assert est.value == pytest.approx(5 / 6)
    samples = [x[:, 0], y[:, 0], x[:, 1], y[:, 1]]
    point, ints = stats.batch_intervals(
        samples, "poi", stats.INTERVAL_METHODS, rng=np.random.default_rng(0), resamples=300
    )
    assert point == pytest.approx(5 / 6)
    for method, (low, high) in ints.items():
        assert low <= point <= high
        # the reverse-percentile (basic) interval need not respect the statistic's range; the rest do
        assert method == "basic" or 0.0 <= low <= high <= 1.0
    u = scipy.stats.mannwhitneyu(x[:, 0], y[:, 0]).statistic / 9
    assert u == pytest.approx(2 / 3)


def test_welch_test_matches_scipy_and_handles_degenerate_samples() -> None:
    a, b = [1.0, 2.0, 3.0], [4.0, 5.0, 6.0, 7.0]
    ref = scipy.stats.ttest_ind(a, b, equal_var=False)
    w = stats.welch_test(a, b)
    assert w.t == pytest.approx(ref.statistic) and w.p == pytest.approx(ref.pvalue)
    assert math.isnan(stats.welch_test([1.0], b).p)
    assert stats.welch_test([0.0, 0.0], [0.0, 0.0]).p == 1.0
    assert stats.welch_test([1.0, 1.0], [0.0, 0.0]).p == 0.0


def test_performance_profile_and_area_under_curve() -> None:
    # task 0: 0.1 0.5 0.9, task 1: 0.2 0.6 NaN. tau 0.4: task 0 2/3 above, task 1 1/2: (2/3 + 1/2) / 2 = 7/12
    m = np.array([[0.1, 0.2], [0.5, 0.6], [0.9, NAN]])
    np.testing.assert_allclose(stats.performance_profile(m, np.array([0.0, 0.4, 1.0])), [1.0, 7 / 12, 0.0])
    # success 0 at step 0, 1 at step 10, 1 at step 20: area 5 + 10 = 15 over a span of 20 -> 0.75
    assert stats.area_under_curve([0, 10, 20], [0.0, 1.0, 1.0]) == pytest.approx(0.75)
    assert stats.area_under_curve([5], [0.3]) == pytest.approx(0.3)


def test_first_reach_and_its_summary_never_average_in_runs_that_did_not_reach() -> None:
    steps = [1000, 2000, 3000, 4000]
    # 0.9 is reached by 9/10 exactly; NaN (an unrecorded rate) never reaches
    assert stats.first_reach(steps, [0.1, 0.5, 0.9, 1.0], 0.9) == 3000.0
    assert stats.first_reach(steps, [0.1, 0.5, 0.9, 1.0], 0.5) == 2000.0
    assert stats.first_reach(steps, [NAN, 0.6, 0.2, 0.4], 0.5) == 2000.0  # the first time, not the last
    assert math.isnan(stats.first_reach(steps, [0.1, 0.2, NAN, 0.8], 0.9))
    assert math.isnan(stats.first_reach([], [], 0.5))
    with pytest.raises(ValueError, match="shape"):
        stats.first_reach([1, 2], [0.5], 0.5)
    # times 2000, 4000, never, never: mean over the two that reached = 3000, SEM = std([2000, 4000]) / sqrt 2
    r = stats.reach_summary([2000.0, 4000.0, NAN, NAN])
    assert (r.mean, r.reached, r.runs, r.not_reached) == (3000.0, 2, 4, 2)
    assert r.sem == pytest.approx(math.sqrt(2_000_000) / math.sqrt(2))
    none = stats.reach_summary([NAN, NAN])
    assert none.reached == 0 and none.runs == 2 and math.isnan(none.mean)


def test_holm_by_hand_leaves_nan_out_of_the_family() -> None:
    # 4 finite p-values (the NaN is no test): sorted 0.005, 0.01, 0.03, 0.04, multiplied by 4, 3, 2, 1:
    # 0.02, 0.03, 0.06, 0.04; the running maximum keeps them monotone: 0.02, 0.03, 0.06, 0.06.
    p = [0.01, 0.04, 0.03, NAN, 0.005]
    np.testing.assert_allclose(stats.holm(p), [0.03, 0.06, 0.06, NAN, 0.02])
    # capped at 1: 2 * 0.5 = 1.0, then max(1.0, 0.6) = 1.0; ties share their adjusted value (2 * 0.02)
    np.testing.assert_allclose(stats.holm([0.6, 0.5]), [1.0, 1.0])
    np.testing.assert_allclose(stats.holm([0.02, 0.02]), [0.04, 0.04])
    # one test is its own family; no finite test leaves everything NaN
    assert stats.holm([0.03]).tolist() == [0.03]
    assert np.isnan(stats.holm([NAN, NAN])).all() and stats.holm([]).size == 0


def test_holm_lies_between_the_raw_p_and_bonferroni() -> None:
    p = np.random.default_rng(0).random(20) ** 3
    adjusted = stats.holm(p)
    assert (adjusted >= p).all() and (adjusted <= np.minimum(20 * p, 1.0) + 1e-15).all()
    # Holm rejects what its step-down definition does: walk up the sorted p while p_(k) < a / (m - k + 1)
    order = np.argsort(p)
    k = 0
    while k < 20 and p[order[k]] < 0.05 / (20 - k):
        k += 1
    assert set(np.flatnonzero(adjusted < 0.05)) == set(order[:k].tolist())


def test_benjamini_hochberg_by_hand_and_against_scipy() -> None:
    # sorted 0.005, 0.01, 0.03, 0.04 times m / rank = 4/1, 4/2, 4/3, 4/4: 0.02, 0.02, 0.04, 0.04; the running
    # minimum from the top keeps them as they are.
    p = [0.01, 0.04, 0.03, NAN, 0.005]
    np.testing.assert_allclose(stats.benjamini_hochberg(p), [0.02, 0.04, 0.04, NAN, 0.02])
    # 0.04 * 2 / 1 = 0.08 at rank 1 but 0.045 * 2 / 2 = 0.045 at rank 2: the minimum from above wins
    np.testing.assert_allclose(stats.benjamini_hochberg([0.04, 0.045]), [0.045, 0.045])
    rng = np.random.default_rng(1)
    q = rng.random(30) ** 2
    np.testing.assert_allclose(stats.benjamini_hochberg(q), scipy.stats.false_discovery_control(q))
    with_nan = np.concatenate([q[:10], [NAN], q[10:]])
    ours = stats.benjamini_hochberg(with_nan)
    assert math.isnan(ours[10])
    np.testing.assert_allclose(np.delete(ours, 10), scipy.stats.false_discovery_control(q))


def test_adjust_pvalues_by_name() -> None:
    p = [0.01, NAN, 0.02]
    np.testing.assert_allclose(stats.adjust_pvalues(p, "holm"), stats.holm(p))
    np.testing.assert_allclose(stats.adjust_pvalues(p, "bh"), stats.benjamini_hochberg(p))
    np.testing.assert_allclose(stats.adjust_pvalues(p, "none"), p)
    with pytest.raises(ValueError, match="unknown correction"):
        stats.adjust_pvalues(p, "sidak")
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        stats.holm([1.5])


def _simulated(
    statistic: str, seeds: int, tasks: int, sims: int, rng: np.random.Generator
) -> tuple[list, float]:
    """`sims` score matrices as `stats.batch_intervals` takes them, from a distribution whose true value of
    `statistic` is known in closed form: identical tasks of beta(2, 8) (mean 0.2, never above 1, so the
    optimality gap is 0.8), N(0.5, 0.2) for the IQM (symmetric: its trimmed mean is 0.5), and for P(X > Y)
    X = Y + 0.1 with Y ~ N(0.5, 0.2): P = Phi(0.1 / (0.2 sqrt 2))."""
    if statistic == "poi":
        pairs = [
            (rng.normal(0.6, 0.2, (sims, seeds)), rng.normal(0.5, 0.2, (sims, seeds))) for _ in range(tasks)
        ]
        return [s for pair in pairs for s in pair], float(scipy.stats.norm.cdf(0.1 / (0.2 * math.sqrt(2))))
    if statistic == "iqm":
        return [rng.normal(0.5, 0.2, (sims, seeds)) for _ in range(tasks)], 0.5
    truth = 0.8 if statistic == "optimality_gap" else 0.2
    return [rng.beta(2.0, 8.0, (sims, seeds)) for _ in range(tasks)], truth


def test_the_default_intervals_cover_where_the_measured_table_says_they_do() -> None:
    """Re-measures a few cells of benchmarks/results/coverage.md: at 3 and 5 seeds, wherever `stats.COVERAGE`
    says the leaderboard's method covers (with a margin of 0.01 over `MIN_COVERAGE`, so 1,000 simulations, a
    standard error of 0.007, can tell), it covers at >= MIN_COVERAGE on a fresh simulation."""
    rng = np.random.default_rng(7)
    checked = 0
    for statistic, method in stats.DEFAULT_INTERVALS.items():
        for (seeds, tasks), recorded in stats.COVERAGE[statistic].items():
            if seeds not in (3, 5) or tasks > 3 or recorded < stats.MIN_COVERAGE + 0.01:
                continue
            samples, truth = _simulated(statistic, seeds, tasks, 1000, rng)
            _, ints = stats.batch_intervals(samples, statistic, [method], rng=rng, resamples=400)
            low, high = ints[method]
            coverage = float(((low <= truth) & (truth <= high)).mean())
            assert coverage >= stats.MIN_COVERAGE, (statistic, method, seeds, tasks, coverage)
            checked += 1
    assert checked >= 2  # the table supports some cell at board seed counts, or this test checks nothing


def test_intervals_are_withheld_exactly_where_the_measured_coverage_is_too_low() -> None:
    rng = np.random.default_rng(0)
    seen = set()
    for statistic in stats.DEFAULT_INTERVALS:
        for seeds, tasks in [(3, 1), (3, 3), (5, 3), (10, 3), (3, 2), (4, 12), (12, 20), (2, 3)]:
            supported = stats.interval_supported(statistic, seeds, tasks)
            seen.add(supported)
            m = rng.random((seeds, tasks))
            est = (
                stats.probability_of_improvement(m, rng.random((seeds, tasks)), resamples=200)
                if statistic == "poi"
                else stats.aggregate_intervals(m, resamples=200)[statistic]
            )
            assert est.supported == supported and math.isfinite(est.low) == supported, (
                statistic,
                seeds,
                tasks,
            )
            assert math.isfinite(est.value)
    # between grid points both neighbours must cover; fewer seeds than the grid's least never do
    for statistic, grid in stats.COVERAGE.items():
        assert not stats.interval_supported(statistic, 2, 3)
        both = grid[3, 1] >= stats.MIN_COVERAGE and grid[3, 3] >= stats.MIN_COVERAGE
        assert stats.interval_supported(statistic, 4, 2) == both
    assert seen == {True, False}  # the cases above include a withheld and a printed interval
