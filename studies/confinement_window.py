#!/usr/bin/env python3
"""The confinement study's breakpoint-free measures (docs/confinement.md), from the finished
results in studies/confinement/results.sql and the specs beside it in specs.json (or a
study database):

- k_win: the least-squares slope of F* = F_bottom / (rho g S R~) against x = h / R~ over a
  fixed window, x in [1.0, 2.5] (h = 10-25 mm at R~ = 10 mm): the second slope without a
  fitted breakpoint, which on these beds sits on its search bound in most runs;
- F_deep: the mean F_bottom over h = 20-25 mm, N.

Both read the same curves the two-segment fit reads; they scatter less per seed because no
breakpoint moves. Writes docs/confinement/window.{md,csv}.

usage: studies/confinement_window.py [results.sql | study.db]
"""
import csv
import json
import math
import os
import sqlite3
import statistics
import sys

G = 9.81
X_LO, X_HI = 1.0, 2.5  # window in h / R~
DEEP = (0.020, 0.025)  # m


def load(path):
    if path.endswith(".db"):
        return sqlite3.connect(path)
    con = sqlite3.connect(":memory:")
    con.executescript(
        "CREATE TABLE results (id INTEGER PRIMARY KEY, spec_hash TEXT, solver_version TEXT, "
        "metrics_json TEXT, fit_json TEXT, created_at INTEGER);"
        "CREATE TABLE curves (result_id INTEGER PRIMARY KEY, csv TEXT);"
    )
    con.executescript(open(path).read())
    return con


def main():
    here = os.path.dirname(os.path.abspath(__file__))
    path = sys.argv[1] if len(sys.argv) > 1 else os.path.join(here, "confinement", "results.sql")
    con = load(path)
    if path.endswith(".db"):
        # run_specs since migration 0005, runs.spec_json before it
        table = "run_specs" if con.execute(
            "SELECT 1 FROM sqlite_master WHERE name = 'run_specs'").fetchone() else "runs"
        specs = {h: json.loads(t) for h, t in con.execute(f"SELECT spec_hash, spec_json FROM {table}")}
    else:
        specs = json.load(open(os.path.join(os.path.dirname(path), "specs.json")))
    rows = []
    for h, metrics, fit, text in con.execute(
        "SELECT r.spec_hash, r.metrics_json, r.fit_json, c.csv FROM results r "
        "JOIN curves c ON c.result_id = r.id"
    ):
        m, f = json.loads(metrics), json.loads(fit)
        spec = specs[h]
        bed, intr, mat = spec["bed"], spec["intruder"], spec["material"]
        r = intr["radius"]
        if intr.get("shape", "cylinder") != "cylinder" or abs(r - 0.010) > 1e-9:
            continue
        rho = mat["density"]
        s_area = math.pi * r * r
        pts = [
            (float(row["depth_m"]), float(row["f_bottom_n"]))
            for row in csv.DictReader(text.splitlines())
        ]
        win = [(h / r, fb / (rho * G * s_area * r)) for h, fb in pts if X_LO <= h / r <= X_HI]
        n = len(win)
        mx = sum(x for x, _ in win) / n
        my = sum(y for _, y in win) / n
        k_win = sum((x - mx) * (y - my) for x, y in win) / sum((x - mx) ** 2 for x, _ in win)
        deep = [fb for h, fb in pts if DEEP[0] <= h <= DEEP[1]]
        rows.append(
            {
                "width_m": bed["width"],
                "lateral": bed.get("lateral", "walls"),
                "height_m": bed["height"],
                "seed": bed["seed"],
                "grains": m["grains"],
                "k": f.get("slope"),
                "h0_over_r": f.get("h0_over_r"),
                "at_bound": f.get("breakpoint_at_bound"),
                "k_win": k_win,
                "f_deep_n": sum(deep) / len(deep),
            }
        )
    rows.sort(key=lambda r: (r["height_m"], r["lateral"], r["width_m"], r["seed"]))
    out = os.path.join(here, "..", "docs", "confinement")
    os.makedirs(out, exist_ok=True)
    cols = ["width_m", "lateral", "height_m", "seed", "grains", "k", "h0_over_r", "at_bound", "k_win", "f_deep_n"]
    with open(os.path.join(out, "window.csv"), "w") as fh:
        w = csv.writer(fh)
        w.writerow(
            ["width_m", "lateral", "height_m", "seed", "grains", "k (fit, 1)", "h0_over_r (1)",
             "breakpoint_at_bound", "k_win (x 1.0-2.5, 1)", "f_deep_n (h 20-25 mm, N)"]
        )
        for r in rows:
            w.writerow([r[c] for c in cols])
    # per point: n, mean, s.d.
    groups = {}
    for r in rows:
        groups.setdefault((r["height_m"], r["lateral"], r["width_m"]), []).append(r)
    lines = [
        "| H (mm) | sides | W (mm) | W/R̃ | n | k (fit) | k_win (x 1.0–2.5) | F_bottom at h 20–25 mm (N) | breakpoints on the bound |",
        "|---|---|---|---|---|---|---|---|---|",
    ]

    def ms(vals, fmt):
        if len(vals) == 1:
            return fmt.format(vals[0])
        return (fmt + " ± " + fmt).format(statistics.mean(vals), statistics.stdev(vals))

    for (h, lat, wid), g in sorted(groups.items()):
        lines.append(
            f"| {h * 1e3:.0f} | {lat} | {wid * 1e3:.0f} | {wid / 0.010:.0f} | {len(g)} | "
            f"{ms([r['k'] for r in g], '{:.2f}')} | {ms([r['k_win'] for r in g], '{:.2f}')} | "
            f"{ms([r['f_deep_n'] for r in g], '{:.3f}')} | {sum(1 for r in g if r['at_bound'])}/{len(g)} |"
        )
    open(os.path.join(out, "window.md"), "w").write("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
