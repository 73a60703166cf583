#!/usr/bin/env python3
"""The precision study's comparison (studies/precision.sh report): per friction value, the
runs each sweep took and the 95% interval of the mean it reached, from the server's own
K(mu) tables (GET /api/v1/tables/k-mu) and sweeps (GET /api/v1/sweeps/{id}).

    precision_compare.py SERVER TOKEN fixed3=ID adaptive=ID adaptive-K=ID \
        [planned=ID planned-K=ID] fixed12=ID

The adaptive sweeps give one more seed at a time (step = "one"); "planned" and "planned-K"
are the same sweeps with step = "planned", whose seed counts are shown in brackets.

Writes markdown to stdout. The intervals are the tables' (Student t, 95%, half-width of the
mean); "n for ±5%" is what the fixed-12 standard deviation says a point needs,
n = (t s / (0.05 |mean|))², solved with t at n − 1 degrees of freedom.
"""
import json
import sys
import urllib.request

from tstats import t95

def get(server, token, path):
    req = urllib.request.Request(server + path, headers={"Authorization": f"Bearer {token}"})
    with urllib.request.urlopen(req) as r:
        return json.load(r)


def rows(table):
    out = {}
    for series in table["series"]:
        for row in series["rows"]:
            out[row["mu"]] = row
    return out


def met(row):
    for stats in (row, row.get("k", {}), row.get("k_lg", {})):
        if isinstance(stats, dict) and stats.get("target_met") is not None:
            return stats["target_met"]
    return None


def n_for(rel, s, mean):
    """Seeds for a 95% half-width of rel·|mean| at standard deviation s."""
    if mean == 0:
        return None
    for n in range(2, 10_000):
        if t95(n - 1) * s / n ** 0.5 <= rel * abs(mean):
            return n
    return None


def planned(row):
    """ " [n]": the seeds of the same point with step = "planned", if that sweep was given."""
    return "" if row is None else f" [{row.get('n_runs', 0)}]"


def cell(stats):
    if not stats or stats.get("ci95") is None:
        return "—"
    return f"±{100 * stats['ci95'] / abs(stats['mean']):.1f}%"


def main():
    server, token = sys.argv[1], sys.argv[2]
    sweeps = dict(a.split("=", 1) for a in sys.argv[3:])
    tables = {name: rows(get(server, token, f"/api/v1/tables/k-mu?sweep={sid}"))
              for name, sid in sweeps.items()}
    runs = {name: get(server, token, f"/api/v1/sweeps/{sid}")["runs"] for name, sid in sweeps.items()}
    print("| sweep | runs |")
    print("|---|---|")
    for name in sweeps:
        print(f"| {name} | {runs[name]} |")
    print()
    print("Per friction value: seeds (n), mean k, and the 95% half-width of the mean of k "
          "(and of K = lg k for the K-target sweep), relative to the mean.")
    print()
    if "planned" in sweeps:
        print("The adaptive sweeps' n is that of one more seed at a time (step = \"one\"); in "
              "brackets, the seeds the same sweep ran with step = \"planned\".")
        print()
    print("| μ_pp | fixed 3: n, k, CI | adaptive (k ±5%): n, CI, met | adaptive (K ±5%): n, "
          "CI of K, met | fixed 12: n, k ± s.d., CI | s.d./mean (12) | n for k ±5% | n for K ±5% |")
    print("|---|---|---|---|---|---|---|---|")
    fixed12 = tables.get("fixed12", {})
    for mu in sorted(fixed12):
        f3 = tables.get("fixed3", {}).get(mu, {})
        ad = tables.get("adaptive", {}).get(mu, {})
        ak = tables.get("adaptive-K", {}).get(mu, {})
        pl = tables.get("planned", {}).get(mu)
        pk = tables.get("planned-K", {}).get(mu)
        f12 = fixed12[mu]
        k12, lg12 = f12["k"], f12["k_lg"]
        yes = {True: "yes", False: "no", None: "—"}
        need_k = n_for(0.05, k12["std"], k12["mean"]) if k12.get("std") is not None else None
        need_lg = n_for(0.05, lg12["std"], lg12["mean"]) if lg12.get("std") is not None else None
        print(
            f"| {mu} "
            f"| {f3.get('n_runs', 0)}, {f3.get('k', {}).get('mean', float('nan')):.2f}, {cell(f3.get('k'))} "
            f"| {ad.get('n_runs', 0)}{planned(pl)}, {cell(ad.get('k'))}, {yes[met(ad)]} "
            f"| {ak.get('n_runs', 0)}{planned(pk)}, {cell(ak.get('k_lg'))}, {yes[met(ak)]} "
            f"| {f12['n_runs']}, {k12['mean']:.2f} ± {k12.get('std') or float('nan'):.2f}, {cell(k12)} "
            f"| {100 * (k12.get('std') or float('nan')) / abs(k12['mean']):.0f}% "
            f"| {need_k or '—'} | {need_lg or '—'} |"
        )


if __name__ == "__main__":
    main()
