"""Statistics over seeds for figures and claims (rliable style: pure functions, named shapes).

Seeds are the replication unit, never episodes: a cell's evaluation episodes are first averaged
per seed (:func:`seed_means`), then every interval is a bootstrap over those per-seed values.

Shapes (one letter per axis, written once here):
- ``per_seed`` ``[S]``: one value per seed of one cell group (algorithm x sweep value).
- ``treatment``, ``baseline`` ``[S]``: per-seed values of two algorithms, matched by seed
  (index ``i`` of both arrays is the same seed; :func:`match_seeds` builds them).
- ``p_values`` ``[M]``: one p-value per sweep value; :func:`holm` corrects across ``M``.

Choices (stated in every figure manifest through :func:`method_description`):
- Interval: percentile bootstrap (``scipy.stats.bootstrap``), 95 %, 10 000 resamples, fixed
  ``random_state`` so re-rendering gives the same numbers. Percentile rather than BCa because BCa
  is undefined for constant samples and unstable with the 3-10 seeds a sweep affords.
- Paired test: paired t-test on ``log(avg_uncertainty)``. Uncertainty is a product of per-visit
  factors, so methods differ by ratios and the log makes the per-seed differences additive and
  closer to normal; the test is then on the geometric-mean ratio. The exact Wilcoxon signed-rank
  test is reported too; with ``n`` seeds its smallest two-sided p-value is ``2 / 2**n``, so with
  fewer than 6 seeds it can never reach p < 0.05 (:func:`wilcoxon_min_p`).
- Multiple comparisons: Holm step-down across the values of one sweep axis.
- Cells with fewer than :data:`FEW_SEEDS` seeds are flagged (rliable recommends at least 5).
- No fake replication: a group whose seeds all give exactly the same value (a deterministic
  baseline evaluated on the same fixed evaluation seeds) is one observation, not ``S``: it
  counts as ``n = 1``, has no interval, and says so (``identical_seeds``;
  :func:`identical_seeds`).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd
from scipy import stats as sps

from uavsearch.errors import ResultsError, UserInputError

FEW_SEEDS = 5
CONFIDENCE = 0.95
N_RESAMPLES = 10_000
BOOTSTRAP_SEED = 0
INTERVAL_METHOD = "percentile"
_LOG_FLOOR = np.finfo(np.float64).tiny  # log of an uncertainty that underflowed to 0


@dataclass(frozen=True)
class Interval:
    """A point estimate with its bootstrap interval over ``n_seeds`` seeds (NaN if n < 2)."""

    estimate: float
    low: float
    high: float
    n_seeds: int

    @property
    def few_seeds(self) -> bool:
        """True when fewer than :data:`FEW_SEEDS` seeds back this estimate."""
        return self.n_seeds < FEW_SEEDS

    def to_dict(self) -> dict[str, float | int | bool]:
        return {**asdict(self), "few_seeds": self.few_seeds}


@dataclass(frozen=True)
class PairedTest:
    """Paired comparison of ``treatment`` against ``baseline`` over ``n_pairs`` matched seeds.

    ``mean_log_ratio`` = mean over seeds of ``log(treatment / baseline)`` (negative: the
    treatment has lower uncertainty); ``geometric_ratio`` = ``exp(mean_log_ratio)``;
    ``effect_size_dz`` = Cohen's d_z of the log differences. p-values are two-sided.
    """

    n_pairs: int
    mean_log_ratio: float
    geometric_ratio: float
    effect_size_dz: float
    t_statistic: float
    t_p_value: float
    wilcoxon_statistic: float
    wilcoxon_p_value: float
    wilcoxon_min_p: float

    def to_dict(self) -> dict[str, float | int]:
        return asdict(self)


def _as_1d(values: Sequence[float] | np.ndarray, field: str) -> np.ndarray:
    """Float64 ``[S]`` array; NaN and inf raise (a NaN seed mean is a broken result)."""
    array = np.asarray(values, dtype=np.float64)
    if array.ndim != 1:
        raise UserInputError(
            field, f"expected a 1-D array of per-seed values, got shape {array.shape}"
        )
    if not np.all(np.isfinite(array)):
        raise UserInputError(field, "per-seed values must be finite (found NaN or inf)")
    return array


def _bootstrap(
    samples: tuple[np.ndarray, ...],
    statistic,
    paired: bool,
    confidence: float,
    n_resamples: int,
    random_state: int,
) -> tuple[float, float]:
    if not 0.0 < confidence < 1.0:
        raise UserInputError("confidence", f"must be in (0, 1), got {confidence}")
    if n_resamples < 100:
        raise UserInputError("n_resamples", f"must be >= 100, got {n_resamples}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", category=RuntimeWarning)
        result = sps.bootstrap(
            samples,
            statistic,
            n_resamples=n_resamples,
            paired=paired,
            vectorized=True,
            confidence_level=confidence,
            method=INTERVAL_METHOD,
            rng=np.random.default_rng(random_state),
        )
    return float(result.confidence_interval.low), float(result.confidence_interval.high)


def mean_ci(
    per_seed: Sequence[float] | np.ndarray,
    confidence: float = CONFIDENCE,
    n_resamples: int = N_RESAMPLES,
    random_state: int = BOOTSTRAP_SEED,
) -> Interval:
    """Mean over seeds with a percentile-bootstrap interval over seeds. ``per_seed`` [S]."""
    x = _as_1d(per_seed, "per_seed")
    if x.size == 0:
        raise UserInputError("per_seed", "needs at least one seed")
    estimate = float(x.mean())
    if x.size < 2:
        return Interval(estimate, math.nan, math.nan, 1)
    low, high = _bootstrap(
        (x,), lambda s, axis: s.mean(axis=axis), False, confidence, n_resamples, random_state
    )
    return Interval(estimate, low, high, int(x.size))


def relative_reduction(
    treatment: Sequence[float] | np.ndarray,
    baseline: Sequence[float] | np.ndarray,
    confidence: float = CONFIDENCE,
    n_resamples: int = N_RESAMPLES,
    random_state: int = BOOTSTRAP_SEED,
) -> Interval:
    """``1 - mean(treatment) / mean(baseline)`` over matched seeds, paired bootstrap interval.

    Positive = the treatment lowers the uncertainty (0.19 = "19 % lower", the paper's wording).
    ``treatment``, ``baseline`` [S], index ``i`` = the same seed in both.
    """
    a = _as_1d(treatment, "treatment")
    b = _as_1d(baseline, "baseline")
    if a.size != b.size:
        raise UserInputError("baseline", f"needs one value per matched seed: {a.size} != {b.size}")
    if a.size == 0:
        raise UserInputError("treatment", "needs at least one matched seed")
    if b.mean() <= 0.0:
        raise UserInputError("baseline", "mean must be > 0 for a relative reduction")
    estimate = float(1.0 - a.mean() / b.mean())
    if a.size < 2 or (identical_seeds(a) and identical_seeds(b)):  # one comparison, not S
        return Interval(estimate, math.nan, math.nan, 1)

    def statistic(sa: np.ndarray, sb: np.ndarray, axis: int) -> np.ndarray:
        return 1.0 - sa.mean(axis=axis) / sb.mean(axis=axis)

    low, high = _bootstrap((a, b), statistic, True, confidence, n_resamples, random_state)
    return Interval(estimate, low, high, int(a.size))


def wilcoxon_min_p(n_pairs: int) -> float:
    """Smallest two-sided exact Wilcoxon signed-rank p-value with ``n_pairs`` nonzero pairs."""
    if n_pairs < 1:
        return math.nan
    return min(1.0, 2.0 / 2.0**n_pairs)


def paired_test(
    treatment: Sequence[float] | np.ndarray, baseline: Sequence[float] | np.ndarray
) -> PairedTest:
    """Paired t-test on log uncertainty, plus exact Wilcoxon signed-rank; both two-sided.

    ``treatment``, ``baseline`` [S] > 0, matched by seed. With fewer than 2 pairs, or both arms
    one value repeated over the seeds (deterministic policies: one comparison, n = 1), every
    test statistic is NaN. All-zero differences give p = 1 (no evidence of any difference),
    also where both arms are one and the same value.
    """
    a = _as_1d(treatment, "treatment")
    b = _as_1d(baseline, "baseline")
    if a.size != b.size:
        raise UserInputError("baseline", f"needs one value per matched seed: {a.size} != {b.size}")
    if np.any(a < 0) or np.any(b < 0):
        raise UserInputError("treatment", "uncertainties must be >= 0 for a log-scale test")
    d = np.log(np.maximum(a, _LOG_FLOOR)) - np.log(np.maximum(b, _LOG_FLOOR))  # [S]
    n = int(d.size)
    mean_d = float(d.mean()) if n else math.nan
    nan = math.nan
    if n >= 2 and identical_seeds(a) and identical_seeds(b) and mean_d != 0.0:
        n = 1  # the same pair S times
    if n < 2:
        return PairedTest(n, mean_d, math.exp(mean_d) if n else nan, nan, nan, nan, nan, nan, nan)
    sd = float(d.std(ddof=1))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", category=RuntimeWarning)
        if np.all(d == 0.0):
            t_stat, t_p, w_stat, w_p = 0.0, 1.0, nan, 1.0
        else:
            t_res = sps.ttest_1samp(d, 0.0)
            t_stat, t_p = float(t_res.statistic), float(t_res.pvalue)
            w_res = sps.wilcoxon(d, zero_method="wilcox", alternative="two-sided")
            w_stat, w_p = float(w_res.statistic), float(w_res.pvalue)
    dz = mean_d / sd if sd > 0 else (0.0 if mean_d == 0 else math.copysign(math.inf, mean_d))
    return PairedTest(
        n_pairs=n,
        mean_log_ratio=mean_d,
        geometric_ratio=math.exp(mean_d),
        effect_size_dz=dz,
        t_statistic=t_stat,
        t_p_value=t_p,
        wilcoxon_statistic=w_stat,
        wilcoxon_p_value=w_p,
        wilcoxon_min_p=wilcoxon_min_p(int(np.count_nonzero(d))),
    )


def holm(p_values: Sequence[float] | np.ndarray) -> np.ndarray:
    """Holm step-down adjusted p-values ``[M]``; NaN entries stay NaN and do not count in M."""
    p = np.asarray(p_values, dtype=np.float64)
    if p.ndim != 1:
        raise UserInputError("p_values", f"expected a 1-D array, got shape {p.shape}")
    adjusted = np.full_like(p, np.nan)
    valid = np.flatnonzero(~np.isnan(p))
    m = valid.size
    if m == 0:
        return adjusted
    if np.any((p[valid] < 0) | (p[valid] > 1)):
        raise UserInputError("p_values", "must lie in [0, 1]")
    order = valid[np.argsort(p[valid], kind="stable")]
    running = 0.0
    for rank, index in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p[index]))
        adjusted[index] = running
    return adjusted


def probability_of_improvement(
    treatment: Sequence[float] | np.ndarray, baseline: Sequence[float] | np.ndarray
) -> float:
    """rliable's P(treatment < baseline) over all seed pairs (lower uncertainty is better)."""
    a = _as_1d(treatment, "treatment")[:, None]  # [S_a, 1]
    b = _as_1d(baseline, "baseline")[None, :]  # [1, S_b]
    if a.size == 0 or b.size == 0:
        return math.nan
    return float(np.mean((a < b) + 0.5 * (a == b)))


def seed_means(
    episodes: pd.DataFrame, by: Sequence[str], value: str = "avg_uncertainty"
) -> pd.DataFrame:
    """Average the episodes of each (``by``..., seed) group: one row per seed and group.

    With a ``cell_id`` column, a group must hold one cell: two cells of one seed that differ in
    something ``by`` does not name (a second grid axis, β, the budget, the recipe) are refused,
    not averaged into one "seed". A NaN episode makes its seed's mean NaN (not skipped).
    """
    missing = [c for c in (*by, "seed", value) if c not in episodes.columns]
    if missing:
        raise UserInputError("results", f"episode rows lack column(s) {missing}")
    keys = [*by, "seed"]
    grouped = episodes.groupby(keys, sort=True, dropna=False)
    if "cell_id" in episodes.columns:
        cells = grouped["cell_id"].nunique()
        pooled = cells[cells > 1]
        if len(pooled):
            where = ", ".join(f"{k}={v}" for k, v in zip(keys, pooled.index[0], strict=True))
            raise ResultsError(
                "spec",
                f"{int(pooled.iloc[0])} cells would be averaged as one seed ({where}"
                f"{f' and {len(pooled) - 1} more groups' if len(pooled) > 1 else ''}): they "
                f"differ in a setting other than {', '.join(by) or 'the seed'} (a second grid "
                "axis, softmax_beta, the budget or the recipe); select the cells of one "
                "setting (a spec that fixes it)",
            )
    out = grouped[value].agg(["mean", "size", "count"]).reset_index()
    out.loc[out["count"] < out["size"], "mean"] = np.nan  # pandas' mean skips NaN
    return out.drop(columns="count").rename(columns={"mean": value, "size": "episodes"})


def identical_seeds(per_seed: Sequence[float] | np.ndarray) -> bool:
    """True when two or more seeds give exactly the same value: one evaluation, not ``S``.

    A deterministic policy (greedy, lawnmower) on the fixed evaluation seeds returns the same
    episodes whatever its run seed, so its "seeds" replicate nothing. ``per_seed`` [S].
    """
    x = np.asarray(per_seed, dtype=np.float64)
    return bool(x.size >= 2 and np.all(x == x[0]))


def summarize(
    per_seed: pd.DataFrame,
    by: Sequence[str],
    value: str = "avg_uncertainty",
    confidence: float = CONFIDENCE,
    n_resamples: int = N_RESAMPLES,
    random_state: int = BOOTSTRAP_SEED,
) -> pd.DataFrame:
    """Mean over seeds with bootstrap CI per ``by`` group of a :func:`seed_means` table.

    Columns: ``by``..., ``mean``, ``ci_low``, ``ci_high``, ``n_seeds``, ``few_seeds``, ``seeds``,
    ``identical_seeds``. A group whose seeds all give the same value (:func:`identical_seeds`)
    has ``n_seeds = 1`` and no interval (NaN); ``seeds`` still lists every seed run, and
    ``few_seeds`` counts those (a deterministic baseline run on 5 seeds is not flagged).
    """
    rows = []
    for key, group in per_seed.groupby(list(by), sort=True, dropna=False):
        key_tuple = key if isinstance(key, tuple) else (key,)
        values = group[value].to_numpy()
        identical = identical_seeds(values)
        interval = mean_ci(
            values[:1] if identical else values, confidence, n_resamples, random_state
        )
        rows.append(
            {
                **dict(zip(by, key_tuple, strict=True)),
                "mean": interval.estimate,
                "ci_low": interval.low,
                "ci_high": interval.high,
                "n_seeds": interval.n_seeds,
                # identical seeds: one exact value, no interval to be rough; few only if few
                # seeds were run
                "few_seeds": len(values) < FEW_SEEDS if identical else interval.few_seeds,
                "seeds": sorted(int(s) for s in group["seed"]),
                "identical_seeds": identical,
            }
        )
    columns = [*by, "mean", "ci_low", "ci_high", "n_seeds", "few_seeds", "seeds", "identical_seeds"]
    return pd.DataFrame(rows, columns=columns)


def match_seeds(
    treatment: Mapping[int, float] | pd.Series, baseline: Mapping[int, float] | pd.Series
) -> tuple[list[int], np.ndarray, np.ndarray]:
    """Seeds present in both (sorted) and the two value arrays ``[S]`` in that seed order."""
    a = dict(treatment.items()) if isinstance(treatment, pd.Series) else dict(treatment)
    b = dict(baseline.items()) if isinstance(baseline, pd.Series) else dict(baseline)
    seeds = sorted(set(a) & set(b))
    return (
        [int(s) for s in seeds],
        np.array([a[s] for s in seeds], dtype=np.float64),
        np.array([b[s] for s in seeds], dtype=np.float64),
    )


@dataclass(frozen=True)
class AxisComparison:
    """Treatment vs baseline at one sweep value ``x``, over the seeds both have.

    ``holm_p`` corrects ``test.t_p_value`` across the values of the axis; ``p_improvement`` is
    rliable's P(treatment < baseline) over all seed pairs.
    """

    x: float
    seeds: list[int]
    treatment_mean: float
    baseline_mean: float
    reduction: Interval
    test: PairedTest
    holm_p: float
    p_improvement: float


def compare_along_axis(
    per_seed: pd.DataFrame,
    axis: str,
    treatment: str,
    baseline: str,
    value: str = "avg_uncertainty",
) -> list[AxisComparison]:
    """Paired comparison at every value of ``axis`` of a :func:`seed_means` table.

    ``per_seed`` has one row per (algorithm, ``axis`` value, seed). Values where the two share
    no seed are left out; Holm runs across the remaining values.
    """
    pending = []
    for x in sorted(per_seed[axis].unique()):
        at_x = per_seed[per_seed[axis] == x]
        a = at_x[at_x["algorithm"] == treatment].set_index("seed")[value]
        b = at_x[at_x["algorithm"] == baseline].set_index("seed")[value]
        seeds, ua, ub = match_seeds(a, b)
        if seeds:
            pending.append((float(x), seeds, ua, ub))
    tests = [paired_test(ua, ub) for _, _, ua, ub in pending]
    adjusted = holm([t.t_p_value for t in tests])
    return [
        AxisComparison(
            x=x,
            seeds=seeds,
            treatment_mean=float(ua.mean()),
            baseline_mean=float(ub.mean()),
            reduction=relative_reduction(ua, ub),
            test=test,
            holm_p=float(p),
            p_improvement=probability_of_improvement(ua, ub),
        )
        for (x, seeds, ua, ub), test, p in zip(pending, tests, adjusted, strict=True)
    ]


def method_description(
    confidence: float = CONFIDENCE,
    n_resamples: int = N_RESAMPLES,
    random_state: int = BOOTSTRAP_SEED,
) -> dict[str, object]:
    """The statistic and interval method, as recorded in every figure manifest."""
    return {
        "replication_unit": "seed (evaluation episodes are averaged per seed first)",
        "statistic": "mean over seeds",
        "interval": f"{confidence:.0%} {INTERVAL_METHOD} bootstrap over seeds (scipy.stats.bootstrap)",
        "confidence": confidence,
        "bootstrap_method": INTERVAL_METHOD,
        "bootstrap_resamples": n_resamples,
        "bootstrap_seed": random_state,
        "few_seeds_threshold": FEW_SEEDS,
        "identical_seeds": "a group whose seeds all give exactly the same value (a deterministic "
        "baseline on the fixed evaluation seeds) counts as n = 1, without an interval",
        "paired_test": "paired t-test on log(avg_uncertainty) over matched seeds, two-sided",
        "secondary_test": "exact Wilcoxon signed-rank over matched seeds, two-sided",
        "multiple_comparisons": "Holm step-down across the values of one sweep axis",
        "relative_reduction": "1 - mean(U_ma_sd3) / mean(U_baseline) over matched seeds, paired bootstrap",
    }
