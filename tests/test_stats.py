"""uavsearch.stats on tiny hand-computed arrays, plus invariants."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uavsearch import stats
from uavsearch.errors import ResultsError, UserInputError

# --- mean_ci -------------------------------------------------------------------------------


def test_mean_ci_three_values_percentile_bounds_are_the_extremes():
    # 27 equally likely resamples of {1,2,3}: P(mean = 1) = P(mean = 3) = 1/27 > 2.5 %,
    # so the 2.5 % and 97.5 % quantiles of the bootstrap distribution are exactly 1 and 3.
    ci = stats.mean_ci([1.0, 2.0, 3.0])
    assert ci.estimate == 2.0
    assert (ci.low, ci.high) == (1.0, 3.0)
    assert ci.n_seeds == 3 and ci.few_seeds


def test_mean_ci_skewed_five_values_hand_computed():
    # x = [1,1,1,1,5]: bootstrap mean = 1 + 0.8 k, k ~ Binomial(5, 0.2).
    # P(k=0) = 0.328 -> 2.5 % quantile 1.0; P(k>=3) = 0.058, P(k>=4) = 0.0067 -> 97.5 % at k=3.
    ci = stats.mean_ci([1.0, 1.0, 1.0, 1.0, 5.0])
    assert ci.estimate == pytest.approx(1.8)
    assert ci.low == pytest.approx(1.0)
    assert ci.high == pytest.approx(3.4)
    assert ci.n_seeds == 5 and not ci.few_seeds


def test_mean_ci_is_deterministic_and_depends_on_seed():
    x = np.sqrt(np.arange(2.0, 12.0))  # 10 distinct values: 10^10 distinct resamples
    a, b = stats.mean_ci(x, n_resamples=200), stats.mean_ci(x, n_resamples=200)
    assert (a.low, a.high) == (b.low, b.high)
    c = stats.mean_ci(x, n_resamples=200, random_state=1)
    assert (a.low, a.high) != (c.low, c.high)


def test_mean_ci_single_seed_has_no_interval_and_constant_is_degenerate():
    one = stats.mean_ci([0.25])
    assert one.estimate == 0.25 and math.isnan(one.low) and math.isnan(one.high)
    assert one.n_seeds == 1 and one.few_seeds
    const = stats.mean_ci([0.5] * 4)
    assert (const.low, const.high) == (0.5, 0.5)


def test_mean_ci_rejects_bad_input():
    with pytest.raises(UserInputError, match="per_seed"):
        stats.mean_ci([])
    with pytest.raises(UserInputError, match="finite"):
        stats.mean_ci([1.0, math.nan])
    with pytest.raises(UserInputError, match="confidence"):
        stats.mean_ci([1.0, 2.0], confidence=1.5)


@settings(max_examples=25, deadline=None)
@given(st.lists(st.floats(1e-6, 1.0), min_size=2, max_size=8))
def test_mean_ci_interval_lies_within_the_sample_range(values):
    ci = stats.mean_ci(values, n_resamples=500)
    tol = 1e-12  # resample means of near-equal values differ by rounding (an ulp), not more
    assert min(values) - tol <= ci.low <= ci.high + tol
    assert ci.high <= max(values) + tol


# --- relative_reduction --------------------------------------------------------------------


def test_relative_reduction_is_paired():
    # Per-seed ratio is exactly 1/2, so every *paired* resample gives 0.5; an unpaired
    # bootstrap would give a wide interval.
    r = stats.relative_reduction([1.0, 2.0, 3.0], [2.0, 4.0, 6.0])
    assert r.estimate == pytest.approx(0.5)
    assert r.low == pytest.approx(0.5) and r.high == pytest.approx(0.5)


def test_relative_reduction_two_seeds_hand_computed():
    # resamples (1,1)/(2,2) -> 0.5, (3,3)/(2,2) -> -0.5, mixed -> 0: CI = [-0.5, 0.5].
    r = stats.relative_reduction([1.0, 3.0], [2.0, 2.0])
    assert r.estimate == pytest.approx(0.0)
    assert (r.low, r.high) == (pytest.approx(-0.5), pytest.approx(0.5))


def test_relative_reduction_is_ratio_of_means_not_mean_of_ratios():
    # mean(a)/mean(b) = 2/4 -> 0.5 ; mean of ratios = (0.1/1 + 3.9/7)/2 = 0.3286 -> 0.671
    r = stats.relative_reduction([0.1, 3.9], [1.0, 7.0])
    assert r.estimate == pytest.approx(0.5)


def test_relative_reduction_rejects_mismatched_lengths():
    with pytest.raises(UserInputError, match="matched seed"):
        stats.relative_reduction([1.0, 2.0], [1.0])


@settings(max_examples=20, deadline=None)
@given(
    st.lists(st.tuples(st.floats(1e-4, 1.0), st.floats(1e-4, 1.0)), min_size=2, max_size=6),
    st.floats(1e-3, 1e3),
)
def test_relative_reduction_is_scale_invariant(pairs, scale):
    a = np.array([p[0] for p in pairs])
    b = np.array([p[1] for p in pairs])
    r1 = stats.relative_reduction(a, b, n_resamples=200)
    r2 = stats.relative_reduction(a * scale, b * scale, n_resamples=200)
    assert r1.estimate == pytest.approx(r2.estimate, rel=1e-9, abs=1e-12)
    assert r1.low == pytest.approx(r2.low, rel=1e-9, abs=1e-12, nan_ok=True)


# --- paired_test ---------------------------------------------------------------------------


def test_two_deterministic_arms_are_one_comparison_not_five():
    """Both arms one value over 5 seeds (deterministic policies): t = -inf and p = 0 were
    reported, and a zero-width interval labelled 5 seeds, while summarize gives each n = 1."""
    test = stats.paired_test([0.010] * 5, [0.012] * 5)
    assert test.n_pairs == 1 and math.isnan(test.t_p_value) and math.isnan(test.wilcoxon_p_value)
    assert test.geometric_ratio == pytest.approx(0.010 / 0.012)
    red = stats.relative_reduction([0.010] * 5, [0.012] * 5)
    assert red.n_seeds == 1 and math.isnan(red.low) and red.estimate == pytest.approx(1 / 6)
    varied = stats.paired_test([0.010, 0.011, 0.009, 0.010, 0.012], [0.012] * 5)
    assert varied.n_pairs == 5 and varied.t_p_value < 0.05  # one deterministic arm: S pairs


def test_paired_test_hand_computed_t_on_logs():
    # log ratios d = [-1, -2, -3]: mean -2, sd 1, t = -2 / (1/sqrt 3) = -2 sqrt 3.
    # df = 2: sf(t) = (1 - t / sqrt(t^2 + 2)) / 2 = (1 - 2 sqrt3 / sqrt14) / 2.
    baseline = np.array([0.5, 0.2, 0.1])
    treatment = baseline * np.exp([-1.0, -2.0, -3.0])
    res = stats.paired_test(treatment, baseline)
    t = 2 * math.sqrt(3)
    assert res.n_pairs == 3
    assert res.mean_log_ratio == pytest.approx(-2.0)
    assert res.geometric_ratio == pytest.approx(math.exp(-2.0))
    assert res.effect_size_dz == pytest.approx(-2.0)
    assert res.t_statistic == pytest.approx(-t)
    assert res.t_p_value == pytest.approx(1 - t / math.sqrt(t * t + 2))
    # all three differences negative: exact Wilcoxon two-sided p = 2 / 2^3
    assert res.wilcoxon_statistic == 0.0
    assert res.wilcoxon_p_value == pytest.approx(0.25)
    assert res.wilcoxon_min_p == pytest.approx(0.25)


def test_paired_test_identical_inputs_and_too_few_pairs():
    same = stats.paired_test([0.1, 0.2, 0.3], [0.1, 0.2, 0.3])
    assert same.t_p_value == 1.0 and same.wilcoxon_p_value == 1.0 and same.mean_log_ratio == 0
    one = stats.paired_test([0.1], [0.2])
    assert one.n_pairs == 1 and math.isnan(one.t_p_value)
    assert one.mean_log_ratio == pytest.approx(math.log(0.5))


def test_wilcoxon_cannot_reach_005_below_six_seeds():
    assert stats.wilcoxon_min_p(5) == pytest.approx(0.0625)
    assert stats.wilcoxon_min_p(6) == pytest.approx(0.03125)
    # the real test agrees: five seeds all in one direction give p = 1/16
    res = stats.paired_test([0.1, 0.1, 0.1, 0.1, 0.1], [0.2, 0.3, 0.4, 0.5, 0.6])
    assert res.wilcoxon_p_value == pytest.approx(0.0625)
    assert res.t_p_value < 0.05


@settings(max_examples=25, deadline=None)
@given(st.lists(st.tuples(st.floats(1e-4, 1.0), st.floats(1e-4, 1.0)), min_size=3, max_size=8))
def test_paired_test_is_antisymmetric(pairs):
    a = np.array([p[0] for p in pairs])
    b = np.array([p[1] for p in pairs])
    ab, ba = stats.paired_test(a, b), stats.paired_test(b, a)
    assert ab.mean_log_ratio == pytest.approx(-ba.mean_log_ratio, abs=1e-12)
    if not math.isnan(ab.t_p_value):
        assert ab.t_p_value == pytest.approx(ba.t_p_value, abs=1e-9)


# --- holm ----------------------------------------------------------------------------------


def test_holm_hand_computed():
    # sorted 0.01*3 = 0.03, 0.03*2 = 0.06, 0.04*1 = 0.04 -> running max 0.06
    np.testing.assert_allclose(stats.holm([0.01, 0.04, 0.03]), [0.03, 0.06, 0.06])
    np.testing.assert_allclose(stats.holm([0.5, 0.9]), [1.0, 1.0])


def test_holm_ignores_nan():
    adjusted = stats.holm([0.01, math.nan, 0.04])
    assert math.isnan(adjusted[1])
    np.testing.assert_allclose(adjusted[[0, 2]], [0.02, 0.04])
    assert np.isnan(stats.holm([math.nan])).all()


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(0.0, 1.0), min_size=1, max_size=10))
def test_holm_invariants(p):
    raw = np.array(p)
    adj = stats.holm(raw)
    assert np.all(adj >= raw - 1e-15) and np.all(adj <= 1.0)
    order = np.argsort(raw, kind="stable")
    assert np.all(np.diff(adj[order]) >= -1e-15)  # monotone in the raw order
    assert adj[order[0]] == pytest.approx(min(1.0, raw.size * raw[order[0]]))


# --- tables --------------------------------------------------------------------------------


def test_seed_means_average_episodes_first():
    # seed 0 has episodes [1, 3] (mean 2), seed 1 has [10]: mean over seeds = 6,
    # not the pooled episode mean 14/3.
    rows = pd.DataFrame(
        {"algorithm": ["a", "a", "a"], "seed": [0, 0, 1], "avg_uncertainty": [1.0, 3.0, 10.0]}
    )
    per_seed = stats.seed_means(rows, by=["algorithm"])
    assert per_seed["avg_uncertainty"].tolist() == [2.0, 10.0]
    assert per_seed["episodes"].tolist() == [2, 1]
    table = stats.summarize(per_seed, by=["algorithm"])
    assert table.loc[0, "mean"] == 6.0
    assert table.loc[0, "seeds"] == [0, 1]
    assert bool(table.loc[0, "few_seeds"])


def test_identical_seeds_are_flagged_few_only_when_few_were_run():
    # a deterministic baseline: n = 1 and no interval, but 5 seeds run is not "few seeds"
    # (a caption said "n = 1 and no interval" and then flagged it "fewer than 5 seeds")
    def table(n: int) -> pd.DataFrame:
        rows = pd.DataFrame({"algorithm": ["g"] * n, "seed": range(n), "avg_uncertainty": 0.3})
        return stats.summarize(stats.seed_means(rows, by=["algorithm"]), by=["algorithm"])

    five, three = table(5), table(3)
    assert bool(five.loc[0, "identical_seeds"]) and five.loc[0, "n_seeds"] == 1
    assert not bool(five.loc[0, "few_seeds"])
    assert bool(three.loc[0, "identical_seeds"]) and bool(three.loc[0, "few_seeds"])


def test_seed_means_refuse_two_cells_of_one_seed_and_keep_nan():
    """Two cells of seed 0 that differ in something ``by`` does not name (here: pairs) were
    averaged into one "seed"; a NaN episode was skipped while ``episodes`` still counted it."""
    rows = pd.DataFrame(
        {
            "algorithm": ["a"] * 4,
            "seed": [0, 0, 1, 1],
            "cell_id": ["c0", "c1", "c2", "c2"],
            "avg_uncertainty": [1.0, 3.0, 10.0, np.nan],
        }
    )
    with pytest.raises(ResultsError, match=r"2 cells would be averaged as one seed \(algorithm=a"):
        stats.seed_means(rows, by=["algorithm"])
    per_seed = stats.seed_means(rows[rows["cell_id"] != "c1"], by=["algorithm"])
    assert per_seed["avg_uncertainty"].iloc[0] == 1.0
    assert math.isnan(per_seed["avg_uncertainty"].iloc[1])
    assert per_seed["episodes"].tolist() == [1, 2]


def test_seed_means_names_missing_columns():
    with pytest.raises(UserInputError, match="seed"):
        stats.seed_means(
            pd.DataFrame({"algorithm": ["a"], "avg_uncertainty": [1.0]}), ["algorithm"]
        )


def test_match_seeds_and_probability_of_improvement():
    seeds, a, b = stats.match_seeds({0: 1.0, 1: 2.0, 3: 5.0}, pd.Series({1: 4.0, 0: 3.0, 2: 9.0}))
    assert seeds == [0, 1]
    np.testing.assert_array_equal(a, [1.0, 2.0])
    np.testing.assert_array_equal(b, [3.0, 4.0])
    # pairs (a<b): 1<3, 1<4, 2<3, 2<4 -> 1; ties count one half
    assert stats.probability_of_improvement([1.0, 2.0], [3.0, 4.0]) == 1.0
    assert stats.probability_of_improvement([1.0, 3.0], [3.0]) == pytest.approx(0.75)  # 1 + 1/2


def test_method_description_names_the_bootstrap():
    d = stats.method_description()
    assert d["bootstrap_resamples"] == stats.N_RESAMPLES and d["bootstrap_seed"] == 0
    assert "percentile" in str(d["interval"])


def test_compare_along_axis_matches_seeds_and_holms_across_x():
    rows = []
    # x = 1: seeds 0-2 both; x = 2: treatment seeds {0, 1}, baseline {1, 2} -> only seed 1;
    # x = 3: no shared seed -> left out.
    for seed, (a, b) in enumerate([(1.0, 2.0), (2.0, 3.0), (3.0, 7.0)]):
        rows += [("t", 1, seed, a), ("b", 1, seed, b)]
    rows += [("t", 2, 0, 5.0), ("t", 2, 1, 1.0), ("b", 2, 1, 4.0), ("b", 2, 2, 9.0)]
    rows += [("t", 3, 0, 1.0), ("b", 3, 1, 1.0)]
    per_seed = pd.DataFrame(rows, columns=["algorithm", "x", "seed", "avg_uncertainty"])
    out = stats.compare_along_axis(per_seed, "x", "t", "b")
    assert [c.x for c in out] == [1.0, 2.0]
    first, second = out
    assert first.seeds == [0, 1, 2]
    assert first.reduction.estimate == pytest.approx(1 - 6 / 12)
    assert first.treatment_mean == 2.0 and first.baseline_mean == 4.0
    # P(t < b) over the 9 seed pairs: t=1 -> 3, t=2 -> 2 + tie 1/2, t=3 -> 1 + tie 1/2
    assert first.p_improvement == pytest.approx(7 / 9)
    assert second.seeds == [1] and second.reduction.estimate == pytest.approx(0.75)
    assert math.isnan(second.test.t_p_value) and math.isnan(second.holm_p)
    # one non-NaN p-value: Holm leaves it unchanged
    assert first.holm_p == pytest.approx(first.test.t_p_value)
