"""robonet.core.stats against known values: closed forms, tabulated critical values, hand-computed cases."""

from __future__ import annotations

import json
import math
import random
from pathlib import Path

import pytest

from robonet.core.stats import (
    betainc,
    fisher_exact_greater,
    format_mean_se,
    mean_se,
    one_sample_t,
    ranks,
    spearman,
    t_two_sided_p,
    welch,
)

RECORDS = Path(__file__).resolve().parent.parent / "studies" / "table1" / "records"


def test_mean_se_by_hand():
    m, se = mean_se([1.0, 2.0, 3.0, 4.0])          # sd = sqrt(5/3), se = sd / 2
    assert m == 2.5 and se == pytest.approx(math.sqrt(5 / 3) / 2, rel=1e-15)
    assert mean_se(iter([3.0, 5.0])) == (4.0, 1.0)  # any iterable
    m, se = mean_se([7.5])                          # one value: its mean, no error
    assert m == 7.5 and math.isnan(se)
    assert all(math.isnan(v) for v in mean_se([1.0, math.nan]))
    with pytest.raises(ZeroDivisionError):
        mean_se([])


def test_format_mean_se():
    assert format_mean_se(309.26, 22.84) == "309.3 ± 22.8"
    assert format_mean_se(9.8, 1.06, digits=2) == "9.80 ± 1.06"
    assert format_mean_se(*mean_se([250.75])) == "250.8"   # one run: the mean alone
    assert format_mean_se(math.nan, 1.0) == "–"
    assert format_mean_se(math.inf) == "–"


def test_ranks_average_ties():
    assert ranks([10.0, 30.0, 20.0]) == [1.0, 3.0, 2.0]
    assert ranks([1.0, 5.0, 5.0]) == [1.0, 2.5, 2.5]
    assert ranks([2.0, 2.0, 2.0, 1.0]) == [3.0, 3.0, 3.0, 1.0]


def _pearson(x, y):
    mx, my = sum(x) / len(x), sum(y) / len(y)
    return (sum((a - mx) * (b - my) for a, b in zip(x, y))
            / math.sqrt(sum((a - mx) ** 2 for a in x) * sum((b - my) ** 2 for b in y)))


def test_spearman_with_ties_is_pearson_of_average_ranks():
    # ranks x = 1, 2.5, 2.5, 4 and y = 1, 3, 2, 4: by hand, Σdxdy = 4.5, Σdx² = 4.5, Σdy² = 5 -> 3 / sqrt(10)
    assert spearman([1, 2, 2, 3], [1, 3, 2, 4]) == pytest.approx(3 / math.sqrt(10), rel=1e-12)
    rng = random.Random(1)
    for _ in range(50):
        n = rng.randint(3, 12)
        x, y = [rng.choice([1, 2, 3, 4]) for _ in range(n)], [rng.choice([0.5, 1.5, 2.5]) for _ in range(n)]
        if len(set(x)) > 1 and len(set(y)) > 1:
            assert spearman(x, y) == pytest.approx(_pearson(ranks(x), ranks(y)), abs=1e-12)


def test_spearman_without_ties_is_the_textbook_formula():
    x, y = [86, 97, 99, 100, 101, 103, 106, 110, 112, 113], [2, 20, 28, 27, 50, 29, 7, 17, 6, 12]
    d2 = sum((a - b) ** 2 for a, b in zip(ranks(x), ranks(y)))
    assert spearman(x, y) == pytest.approx(1 - 6 * d2 / (10 * (10 ** 2 - 1)), abs=1e-12)
    assert spearman(x, y) == pytest.approx(-29 / 165, abs=1e-12)   # Σd² = 194: the well-known example
    assert spearman([1, 2, 3], [9, 5, 1]) == pytest.approx(-1.0)
    assert math.isnan(spearman([1, 1, 1], [1, 2, 3])) and math.isnan(spearman([1.0], [2.0]))
    with pytest.raises(ValueError):
        spearman([1, 2], [1, 2, 3])


def test_betainc_closed_forms():
    for x in (0.0, 0.01, 0.3, 0.5, 0.77, 0.999, 1.0):
        assert betainc(1, 1, x) == pytest.approx(x, abs=1e-14)
        assert betainc(3.5, 1, x) == pytest.approx(x ** 3.5, abs=1e-14)
        assert betainc(1, 2.5, x) == pytest.approx(1 - (1 - x) ** 2.5, abs=1e-14)
        assert betainc(0.5, 0.5, x) == pytest.approx(2 / math.pi * math.asin(math.sqrt(x)), abs=1e-13)
    assert betainc(40, 40, 0.5) == pytest.approx(0.5, abs=1e-14)
    with pytest.raises(ValueError):
        betainc(0, 1, 0.5)


def test_t_p_closed_forms_and_table():
    for t in (0.0, 0.3, 1.0, 2.0, 7.5):
        assert t_two_sided_p(t, 1) == pytest.approx(1 - 2 / math.pi * math.atan(t), abs=1e-13)   # Cauchy
        assert t_two_sided_p(-t, 2) == pytest.approx(1 - t / math.sqrt(2 + t * t), abs=1e-13)
    # tabulated two-sided 5 % critical values of Student's t
    for dof, critical in ((1, 12.706), (4, 2.776), (10, 2.228), (30, 2.042), (1000, 1.962)):
        assert t_two_sided_p(critical, dof) == pytest.approx(0.05, abs=2e-4)
    assert t_two_sided_p(math.inf, 3) == 0.0 and math.isnan(t_two_sided_p(math.nan, 3))


def test_welch_by_hand():
    # a: mean 1, variance 2; b: mean 4, variance 2 -> t = -3 / sqrt(2), dof = 2, p = 1 - 3 / sqrt(13)
    t, dof, p = welch([0.0, 2.0], [3.0, 5.0])
    assert t == pytest.approx(-3 / math.sqrt(2)) and dof == pytest.approx(2.0) and p == pytest.approx(1 - 3 / math.sqrt(13))
    # unequal sizes and variances: va/na = 2.5/5, vb/nb = 4/3
    t, dof, p = welch([1, 2, 3, 4, 5], [2, 4, 6])
    s2 = 0.5 + 4 / 3
    assert t == pytest.approx(-1 / math.sqrt(s2))
    assert dof == pytest.approx(s2 ** 2 / (0.5 ** 2 / 4 + (4 / 3) ** 2 / 2))
    assert p == pytest.approx(t_two_sided_p(t, dof))
    assert welch([2, 4, 6], [1, 2, 3, 4, 5])[2] == pytest.approx(p)   # symmetric
    assert all(math.isnan(v) for v in welch([1.0], [1.0, 2.0]))
    t, dof, p = welch([1.0, 1.0], [2.0, 2.0])
    assert t == -math.inf and math.isnan(dof) and math.isnan(p)


def test_one_sample_t_by_hand():
    t, dof, p = one_sample_t([1.0, 3.0])   # mean 2, se 1: t = 2 on one degree of freedom
    assert (t, dof) == (2.0, 1) and p == pytest.approx(1 - 2 / math.pi * math.atan(2))
    t, dof, p = one_sample_t([5.0, 7.0], mu=6.0)
    assert t == 0.0 and p == pytest.approx(1.0)
    assert one_sample_t([3.0, 3.0])[2] == 0.0 and math.isnan(one_sample_t([3.0])[2])


def test_against_scipy_where_installed():
    stats = pytest.importorskip("scipy.stats")
    rng = random.Random(2)
    for _ in range(200):
        a = [rng.gauss(0, rng.uniform(0.1, 5)) for _ in range(rng.randint(2, 9))]
        b = [rng.gauss(rng.uniform(-3, 3), rng.uniform(0.1, 5)) for _ in range(rng.randint(2, 9))]
        ref = stats.ttest_ind(a, b, equal_var=False)
        t, dof, p = welch(a, b)
        assert (t, dof, p) == pytest.approx((ref.statistic, ref.df, ref.pvalue), abs=1e-10)
        ref = stats.ttest_1samp(a, 0.0)
        assert one_sample_t(a)[::2] == pytest.approx((ref.statistic, ref.pvalue), abs=1e-10)
        x, y = [rng.choice([1, 2, 3]) for _ in a], [rng.random() for _ in a]
        if len(set(x)) > 1:
            assert spearman(x, y) == pytest.approx(stats.spearmanr(x, y).statistic, abs=1e-12)


def _best_returns(cell: str) -> list[float]:
    """The best finally trained design's return of each seed (an Ant-v5 training's result.json)."""
    out = []
    for d in sorted((RECORDS / cell).glob("seed*")):
        if (d / "summary.json").is_file():
            out.append(json.loads((d / "summary.json").read_text())["best"][0]["final_return"])
        else:
            out.append(json.loads((d / "result.json").read_text())["final_return"])
    return out


@pytest.mark.skipif(not RECORDS.is_dir(), reason="the Table I records are not in this checkout")
def test_welch_reproduces_the_table1_figures_in_the_docs():
    """docs/results.md: RoboNet's incline lead over random search, Welch on 5 and 3 seeds: 5.9 dof, p = 0.13."""
    t, dof, p = welch(_best_returns("incline-robonet"), _best_returns("incline-random"))
    assert round(dof, 1) == 5.9 and round(p, 2) == 0.13 and t > 0
    _, _, p = welch(_best_returns("incline-ant"), _best_returns("incline-vanilla"))
    assert round(p, 2) == 0.03


def test_fisher_exact_by_hand():
    # 2 climbers of 5 against 1 of 11: C(3,2)C(13,3) + C(3,3)C(13,2) over C(16,5) = 936 / 4368
    assert fisher_exact_greater(2, 5, 1, 11) == pytest.approx(936 / 4368)
    assert fisher_exact_greater(0, 5, 3, 11) == pytest.approx(1.0)
    assert fisher_exact_greater(3, 3, 0, 3) == pytest.approx(1 / 20)   # the lady tasting tea, 3 of 3 cups
    with pytest.raises(ValueError):
        fisher_exact_greater(4, 3, 0, 3)
