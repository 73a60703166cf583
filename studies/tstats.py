"""Student t for the studies' scripts (pure Python, no packages): the two-sided 95% quantile
t(0.975, df) and a two-sided p. One copy, imported by precision_compare.py,
precision_coverage.py and grain_scale_compare.py.
"""

import math

# two-sided 95% Student t quantiles, degrees of freedom 1..30 (beyond, the Cornish-Fisher
# expansion in 1/df, within 1e-5 of the exact quantile: the server's seeds_wanted uses the
# exact one, and a rounder approximation asked for one seed less at the margin)
T95 = [12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179,
       2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064,
       2.060, 2.056, 2.052, 2.048, 2.045, 2.042]


def t95(df):
    """t(0.975, df), df >= 1."""
    if df <= len(T95):
        return T95[df - 1]
    z = 1.959963985
    g = [
        (z**3 + z) / 4,
        (5 * z**5 + 16 * z**3 + 3 * z) / 96,
        (3 * z**7 + 19 * z**5 + 17 * z**3 - 15 * z) / 384,
        (79 * z**9 + 776 * z**7 + 1482 * z**5 - 1920 * z**3 - 945 * z) / 92160,
    ]
    return z + sum(gk / df ** (k + 1) for k, gk in enumerate(g))


def two_sided_p(t, df):
    """Two-sided p of Student's t with df (real, > 0) degrees of freedom (Simpson on the
    density)."""
    t = abs(t)
    c = math.exp(math.lgamma((df + 1) / 2) - math.lgamma(df / 2)) / math.sqrt(df * math.pi)
    f = lambda x: c * (1 + x * x / df) ** (-(df + 1) / 2)  # noqa: E731
    steps = 2000
    h = t / steps
    s = f(0) + f(t) + sum((4 if i % 2 else 2) * f(i * h) for i in range(1, steps))
    return max(0.0, 1 - 2 * s * h / 3)
