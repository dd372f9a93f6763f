"""The few statistics the reports and the studies share, in plain Python (no torch, no scipy).

- :func:`mean_se` and :func:`format_mean_se`: a mean and its standard error, written ``mean ± se``
  (the same figures and text as ``robonet.report``'s functions of those names);
- :func:`spearman`: Spearman's rank correlation, ties given their average rank;
- :func:`welch`: Welch's two-sample t-test (unequal variances), two-sided;
- :func:`one_sample_t`: Student's one-sample t-test, two-sided (a paired test on the differences);
- :func:`fisher_exact_greater`: Fisher's exact test of two success counts, one-sided;
- :func:`t_two_sided_p`: the two-sided p-value of a t statistic, from the regularised incomplete
  beta function (:func:`betainc`).

Importing this module costs nothing (``math`` only), so a script's ``--help`` can use it.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

__all__ = ["betainc", "fisher_exact_greater", "format_mean_se", "mean_se", "one_sample_t", "ranks", "spearman",
           "t_two_sided_p", "welch"]


def mean_se(values: Iterable[float]) -> tuple[float, float]:
    """The mean and its standard error (sample standard deviation / sqrt(n)); NaN error for one value.

    An empty sequence raises ``ZeroDivisionError``; a NaN among the values makes both NaN."""
    xs = list(values)
    m = sum(xs) / len(xs)
    if len(xs) < 2:
        return m, math.nan
    return m, math.sqrt(sum((x - m) ** 2 for x in xs) / (len(xs) - 1) / len(xs))


def format_mean_se(mean: float, se: float = math.nan, digits: int = 1) -> str:
    """``mean ± se``; only the mean for a single run; a dash where there is no figure."""
    if not math.isfinite(mean):
        return "–"
    return f"{mean:.{digits}f}" if not math.isfinite(se) else f"{mean:.{digits}f} ± {se:.{digits}f}"


def ranks(values: Sequence[float]) -> list[float]:
    """1-based ranks; tied values share the average of the ranks they span (``[1, 5, 5] -> [1, 2.5, 2.5]``)."""
    order = sorted(range(len(values)), key=lambda i: values[i])
    out = [0.0] * len(values)
    i = 0
    while i < len(order):
        j = i
        while j + 1 < len(order) and values[order[j + 1]] == values[order[i]]:
            j += 1
        for k in range(i, j + 1):
            out[order[k]] = (i + j) / 2 + 1
        i = j + 1
    return out


def _pearson(x: Sequence[float], y: Sequence[float]) -> float:
    mx, my = sum(x) / len(x), sum(y) / len(y)
    sxy = sum((a - mx) * (b - my) for a, b in zip(x, y))
    sxx, syy = sum((a - mx) ** 2 for a in x), sum((b - my) ** 2 for b in y)
    return sxy / math.sqrt(sxx * syy) if sxx > 0 and syy > 0 else math.nan


def spearman(x: Sequence[float], y: Sequence[float]) -> float:
    """Spearman's ρ: Pearson's correlation of the average ranks (ties allowed).

    NaN when either side is constant or has fewer than two values; the lengths must match."""
    if len(x) != len(y):
        raise ValueError(f"spearman: {len(x)} values against {len(y)}")
    if len(x) < 2:
        return math.nan
    return _pearson(ranks(x), ranks(y))


def betainc(a: float, b: float, x: float) -> float:
    """The regularised incomplete beta function I_x(a, b), for a, b > 0 and 0 <= x <= 1.

    Its continued fraction (evaluated by the modified Lentz method) converges fast for
    x < (a + 1) / (a + b + 2); above that the symmetry I_x(a, b) = 1 - I_{1-x}(b, a) is used."""
    if not (a > 0 and b > 0) or not 0.0 <= x <= 1.0:
        raise ValueError(f"betainc: needs a, b > 0 and 0 <= x <= 1, got a={a}, b={b}, x={x}")
    if x == 0.0 or x == 1.0:
        return x
    log_front = math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x) + b * math.log1p(-x)
    if x > (a + 1) / (a + b + 2):
        return 1.0 - betainc(b, a, 1.0 - x)
    tiny, eps = 1e-300, 1e-15
    c, d = 1.0, 1.0 - (a + b) * x / (a + 1)
    d = 1.0 / (d if abs(d) > tiny else tiny)
    f = d
    for m in range(1, 10_000):
        for numerator in (m * (b - m) * x / ((a + 2 * m - 1) * (a + 2 * m)),
                          -(a + m) * (a + b + m) * x / ((a + 2 * m) * (a + 2 * m + 1))):
            d = 1.0 + numerator * d
            d = 1.0 / (d if abs(d) > tiny else tiny)
            c = 1.0 + numerator / c
            c = c if abs(c) > tiny else tiny
            f *= c * d
        if abs(c * d - 1.0) < eps:
            break
    return math.exp(log_front) * f / a


def t_two_sided_p(t: float, dof: float) -> float:
    """P(|T| >= |t|) for Student's t with ``dof`` (real, > 0) degrees of freedom; NaN if either is NaN."""
    if math.isnan(t) or math.isnan(dof) or dof <= 0:
        return math.nan
    if math.isinf(t):
        return 0.0
    return betainc(dof / 2, 0.5, dof / (dof + t * t))


def _variance(xs: Sequence[float]) -> float:
    m = sum(xs) / len(xs)
    return sum((x - m) ** 2 for x in xs) / (len(xs) - 1)


def welch(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float]:
    """Welch's t-test of mean(a) against mean(b): ``(t, dof, p)``, p two-sided, dof Welch–Satterthwaite's.

    The same figures as ``scipy.stats.ttest_ind(a, b, equal_var=False)``. Each side needs two values
    or more (else all three are NaN); with no variance on either side, ``dof`` and ``p`` are NaN."""
    if len(a) < 2 or len(b) < 2:
        return math.nan, math.nan, math.nan
    va, vb = _variance(a) / len(a), _variance(b) / len(b)
    diff = sum(a) / len(a) - sum(b) / len(b)
    if va + vb == 0:
        return (math.copysign(math.inf, diff) if diff else math.nan), math.nan, math.nan
    t = diff / math.sqrt(va + vb)
    dof = (va + vb) ** 2 / (va ** 2 / (len(a) - 1) + vb ** 2 / (len(b) - 1))
    return t, dof, t_two_sided_p(t, dof)


def one_sample_t(values: Sequence[float], mu: float = 0.0) -> tuple[float, float, float]:
    """Student's one-sample t-test of mean(values) against ``mu``: ``(t, dof, p)``, p two-sided.

    On paired differences it is the paired t-test (``scipy.stats.ttest_1samp``'s figures). Needs two
    values or more (else NaN); with no variance, ``t`` is ±inf (or NaN) and ``p`` 0 (or NaN)."""
    n = len(values)
    if n < 2:
        return math.nan, math.nan, math.nan
    m, se = mean_se(values)
    if se == 0:
        return (math.copysign(math.inf, m - mu) if m != mu else math.nan), n - 1, (0.0 if m != mu else math.nan)
    t = (m - mu) / se
    return t, n - 1, t_two_sided_p(t, n - 1)


def fisher_exact_greater(k1: int, n1: int, k2: int, n2: int) -> float:
    """Fisher's exact test, one-sided: the probability that the first group holds ``k1`` or more of the
    ``k1 + k2`` successes when ``n1`` of the ``n1 + n2`` trials are drawn for it at random (hypergeometric)."""
    if not (0 <= k1 <= n1 and 0 <= k2 <= n2):
        raise ValueError(f"fisher_exact_greater: needs 0 <= k <= n, got {k1} of {n1} and {k2} of {n2}")
    total, hits = n1 + n2, k1 + k2
    return sum(math.comb(hits, x) * math.comb(total - hits, n1 - x)
               for x in range(k1, min(n1, hits) + 1)) / math.comb(total, n1)
