#!/usr/bin/env python3
"""How often does a replicate point's stopped interval cover the true mean?

The server's `[replicates]` rule with `step = "one"` (README "Replicates to a target error
bar") stops a point at the least n >= min whose first n seeds give a Student-t 95%
half-width h = t(0.975, n - 1) s / sqrt(n) <= rel_ci |mean|, or at max. Stopping at the
first n that meets the target favours samples whose first seeds happen to agree, so the
stopped interval covers the true mean less often than 95%. This script measures how much
less, by Monte Carlo, for seeds whose target is normal with a relative scatter cv (s.d. over
mean), as k's is on the precision study's bed (cv 11-18%, docs/precision.md).

Usage: studies/precision_coverage.py [POINTS]   (default 20000 simulated points per row;
deterministic: the same table every time). Pure Python, no packages.
"""

import math
import random
import sys

from tstats import t95

def interval(xs):
    """Mean and Student-t 95% half-width of the mean of xs."""
    n = len(xs)
    mean = sum(xs) / n
    s = math.sqrt(sum((x - mean) ** 2 for x in xs) / (n - 1))
    return mean, t95(n - 1) * s / math.sqrt(n)


def stopped_point(draw, rel_ci, lo, hi):
    """One point under the rule: (n, met, mean, half-width)."""
    xs = [draw() for _ in range(lo)]
    while True:
        mean, h = interval(xs)
        if h <= rel_ci * abs(mean):
            return len(xs), True, mean, h
        if len(xs) == hi:
            return len(xs), False, mean, h
        xs.append(draw())


def main():
    points = int(sys.argv[1]) if len(sys.argv) > 1 else 20000
    rel_ci, hi = 0.05, 12
    print(f"rel_ci = {rel_ci}, max = {hi}; seeds normal with mean 1 and s.d. cv; "
          f"{points} points a row")
    print()
    print("| cv | min | mean seeds | met | coverage, met points | coverage, all | "
          "coverage, fixed 12 |")
    print("|---|---|---|---|---|---|---|")
    for cv in (0.03, 0.05, 0.08, 0.12, 0.15, 0.18):
        for lo in (3, 5):
            rng = random.Random(f"{cv}-{lo}")
            draw = lambda: rng.gauss(1.0, cv)  # noqa: E731
            seeds = met = covered = covered_met = covered_fixed = 0
            for _ in range(points):
                n, ok, mean, h = stopped_point(draw, rel_ci, lo, hi)
                inside = abs(mean - 1.0) <= h
                seeds += n
                met += ok
                covered += inside
                covered_met += inside and ok
                m12, h12 = interval([draw() for _ in range(12)])
                covered_fixed += abs(m12 - 1.0) <= h12
            met_cov = f"{100 * covered_met / met:.1f}%" if met else "—"
            print(f"| {cv:.2f} | {lo} | {seeds / points:.1f} | {100 * met / points:.0f}% | "
                  f"{met_cov} | {100 * covered / points:.1f}% | "
                  f"{100 * covered_fixed / points:.1f}% |")


if __name__ == "__main__":
    main()
