"""Binomial statistics for trial outcomes: Wilson intervals and the exact McNemar test.

Host-side numpy/python code (metrics run after the jitted evaluation).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from fractions import Fraction
from statistics import NormalDist

import numpy as np


def _z(confidence: float) -> float:
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}.")
    return NormalDist().inv_cdf(0.5 + confidence / 2.0)


def wilson_interval(k: float, n: float, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion k / n.

    Args:
        k: number of successes, 0 <= k <= n (may be fractional for effective counts).
        n: number of trials; n = 0 gives the uninformative interval (0, 1), the limit of the
            formula as n -> 0.
        confidence: two-sided coverage, default 0.95 (z = 1.95996).

    Returns:
        (lo, hi) in [0, 1].

    Raises:
        ValueError: negative counts or k > n.
    """
    if n < 0 or k < 0 or k > n:
        raise ValueError(f"Need 0 <= k <= n, got k={k}, n={n}.")
    if n == 0:
        return 0.0, 1.0
    z = _z(confidence)
    p = k / n
    denom = 1.0 + z * z / n
    center = (p + z * z / (2 * n)) / denom
    half = z / denom * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return max(0.0, center - half), min(1.0, center + half)


@dataclasses.dataclass(frozen=True)
class Proportion:
    """A rate with its confidence interval.

    Attributes:
        p: point estimate (NaN when n = 0).
        lo: lower bound.
        hi: upper bound.
        k: successes (total over strata for an average).
        n: trials (total over strata for an average).
    """

    p: float
    lo: float
    hi: float
    k: int
    n: int

    def format(self, digits: int = 1) -> str:
        """``'80.0% [49.0, 94.3]'``; ``'n/a'`` when there are no trials."""
        if self.n == 0 or math.isnan(self.p):
            return "n/a"
        f = f"{{:.{digits}f}}"
        return f"{f.format(100 * self.p)}% [{f.format(100 * self.lo)}, {f.format(100 * self.hi)}]"


def wilson(k: int, n: int, confidence: float = 0.95) -> Proportion:
    """k / n with its Wilson interval as a ``Proportion``."""
    lo, hi = wilson_interval(k, n, confidence)
    return Proportion(p=k / n if n else math.nan, lo=lo, hi=hi, k=int(k), n=int(n))


def mean_of_proportions(
    ks: Sequence[int], ns: Sequence[int], confidence: float = 0.95
) -> Proportion:
    """Unweighted mean of per-stratum rates (the paper's "Average" over suites) with an interval.

    The point estimate is ``mean_s(k_s / n_s)`` over strata with n_s > 0, as the paper averages
    suite rates. The interval is a Wilson interval at the effective sample size
    ``n_eff = p (1 - p) / Var(p)`` with ``Var(p) = sum_s p_s (1 - p_s) / n_s / S^2``; when that
    variance is 0 (every stratum at 0% or 100%) ``n_eff = S^2 / sum_s 1 / n_s``. With one stratum
    this is exactly ``wilson(k, n)``.

    Args:
        ks: successes per stratum.
        ns: trials per stratum.
        confidence: two-sided coverage.

    Returns:
        ``Proportion`` with k, n the totals over strata; n/a when no stratum has trials.
    """
    pairs = [(int(k), int(n)) for k, n in zip(ks, ns, strict=True) if n > 0]
    if not pairs:
        return Proportion(math.nan, 0.0, 1.0, 0, 0)
    num = len(pairs)
    rates = np.array([k / n for k, n in pairs])
    sizes = np.array([n for _, n in pairs], dtype=float)
    p = float(rates.mean())
    var = float(np.sum(rates * (1 - rates) / sizes)) / num**2
    n_eff = p * (1 - p) / var if var > 0 else num**2 / float(np.sum(1.0 / sizes))
    lo, hi = wilson_interval(min(p * n_eff, n_eff), n_eff, confidence)
    return Proportion(p, lo, hi, sum(k for k, _ in pairs), int(sizes.sum()))


def mcnemar_exact(b: int, c: int) -> float:
    """Exact two-sided McNemar p-value: binomial test of b vs c discordant pairs at 1/2.

    ``p = min(1, 2 * P[X <= min(b, c)])`` with ``X ~ Binomial(b + c, 1/2)``; ``p = 1`` without
    discordant pairs. Computed in exact rational arithmetic.

    Args:
        b: pairs where only the first condition succeeded.
        c: pairs where only the second condition succeeded.

    Returns:
        The two-sided p-value in [0, 1].
    """
    if b < 0 or c < 0:
        raise ValueError(f"Discordant counts must be >= 0, got b={b}, c={c}.")
    n = b + c
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(min(b, c) + 1))
    return float(min(Fraction(1), Fraction(2 * tail, 2**n)))


@dataclasses.dataclass(frozen=True)
class McNemar:
    """Paired comparison of two conditions on the same units (task, seed).

    Attributes:
        b: baseline succeeded, treatment failed.
        c: baseline failed, treatment succeeded.
        n: number of pairs.
        p_value: exact two-sided McNemar p-value.
    """

    b: int
    c: int
    n: int
    p_value: float

    @property
    def delta(self) -> float:
        """Treatment minus baseline rate over the pairs (NaN without pairs)."""
        return (self.c - self.b) / self.n if self.n else math.nan

    def format(self) -> str:
        """``'+12.0 pp (b=3, c=15) p=0.0075'``; ``'n/a'`` without pairs."""
        if self.n == 0:
            return "n/a"
        return f"{100 * self.delta:+.1f} pp (b={self.b}, c={self.c}) p={self.p_value:.4f}"


def paired_mcnemar(baseline: Sequence[bool], treatment: Sequence[bool]) -> McNemar:
    """Exact McNemar test for paired binary outcomes.

    Args:
        baseline: bool[N] outcomes of the baseline condition.
        treatment: bool[N] outcomes of the treatment on the same units, same order.

    Returns:
        ``McNemar`` with the discordant counts and p-value.
    """
    x = np.asarray(baseline, dtype=bool)
    y = np.asarray(treatment, dtype=bool)
    if x.shape != y.shape or x.ndim != 1:
        raise ValueError(f"Need two bool[N] arrays of one shape, got {x.shape} and {y.shape}.")
    b = int(np.sum(x & ~y))
    c = int(np.sum(~x & y))
    return McNemar(b=b, c=c, n=int(x.size), p_value=mcnemar_exact(b, c))
