#!/usr/bin/env python3
"""The confinement study's breakpoint-free measures (docs/confinement.md), from the finished
results in studies/confinement/results.sql and the specs beside it in specs.json (or a
study database):

- k_win: the least-squares slope of F* = F_bottom / (rho g S R~) against x = h / R~ over a
  fixed window, x in [1.0, 2.5] (h = 10-25 mm at R~ = 10 mm): the second slope without a
  fitted breakpoint, which on these beds sits on its search bound in most runs;
- F_deep: the mean F_bottom over h = 20-25 mm, N;
- the mean F_bottom in each 5 mm band of depth, h = 0-5, ..., 20-25 mm, N.

They read the same curves the two-segment fit reads; they scatter less per seed because no
breakpoint moves. Against the wide-box reference (every run at H = 60 mm with W/R~ >= 10,
both sides) each point gets its mean's departure and Welch's t for F_deep and k_win, and
its departure in every band. Writes docs/confinement/window.{md,csv} and
docs/confinement/reference.md.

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
BANDS = [(0.005 * i, 0.005 * (i + 1)) for i in range(5)]  # m
REF_WIDTH = 0.10  # m: W/R~ >= 10 is the wide-box reference
# the bed's state per run, in window.csv and, side against side, in reference.md
BED_COLS = ["pours", "fill_height_m", "surface_z_m", "solid_fraction"]
BED_HEADER = ["pours (1)", "fill_height_m (m)", "surface_z_m (under the intruder, m)",
              "solid_fraction (interior, 1)"]


def curve_measures(text, rho, r):
    """k_win, F_deep (N) and the band means (N) of one curve: `text` a curve CSV (depth_m,
    f_bottom_n, ...), rho the grain density (kg/m^3), r the intruder's radius (m)."""
    s_area = math.pi * r * r
    pts = [
        (float(row["depth_m"]), float(row["f_bottom_n"]))
        for row in csv.DictReader(text.splitlines())
    ]
    win = [(h / r, fb / (rho * G * s_area * r)) for h, fb in pts if X_LO <= h / r <= X_HI]
    mx = sum(x for x, _ in win) / len(win)
    my = sum(y for _, y in win) / len(win)
    k_win = sum((x - mx) * (y - my) for x, y in win) / sum((x - mx) ** 2 for x, _ in win)
    deep = [fb for h, fb in pts if DEEP[0] <= h <= DEEP[1]]
    return {
        "k_win": k_win,
        "f_deep_n": sum(deep) / len(deep),
        "bands": [statistics.mean([fb for h, fb in pts if lo <= h < hi]) for lo, hi in BANDS],
    }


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


def finished(path):
    """(spec, metrics, fit, curve CSV) of every finished result in `path` (results.sql with
    specs.json beside it, or a study database), spec, metrics and fit parsed."""
    con = load(path)
    if path.endswith(".db"):
        # run_specs since migration 0005, runs.spec_json before it
        table = "run_specs" if con.execute(
            "SELECT 1 FROM sqlite_master WHERE name = 'run_specs'").fetchone() else "runs"
        specs = {h: json.loads(t) for h, t in con.execute(f"SELECT spec_hash, spec_json FROM {table}")}
    else:
        specs = json.load(open(os.path.join(os.path.dirname(path), "specs.json")))
    for h, metrics, fit, text in con.execute(
        "SELECT r.spec_hash, r.metrics_json, r.fit_json, c.csv FROM results r "
        "JOIN curves c ON c.result_id = r.id"
    ):
        yield specs[h], json.loads(metrics), json.loads(fit), text


def mean_sd(vals, fmt):
    """`vals` as "mean ± s.d." in the format `fmt`, or the one value."""
    if len(vals) == 1:
        return fmt.format(vals[0])
    return (fmt + " ± " + fmt).format(statistics.mean(vals), statistics.stdev(vals))


def main():
    here = os.path.dirname(os.path.abspath(__file__))
    path = sys.argv[1] if len(sys.argv) > 1 else os.path.join(here, "confinement", "results.sql")
    rows = []
    for spec, m, f, text in finished(path):
        bed, intr, mat = spec["bed"], spec["intruder"], spec["material"]
        r = intr["radius"]
        if intr.get("shape", "cylinder") != "cylinder" or abs(r - 0.010) > 1e-9:
            continue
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
                # the bed as the run found it: how often it was poured, its fill height, the
                # surface under the intruder (the origin of h) and its interior solid fraction
                "pours": m["bed"]["pours"],
                "fill_height_m": m["bed"]["fill_height_m"],
                "surface_z_m": m["surface_z_m"],
                "solid_fraction": m["solid_fraction"],
                **curve_measures(text, mat["density"], r),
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
            + [f"f_bottom_n (h {lo * 1e3:.0f}-{hi * 1e3:.0f} mm, N)" for lo, hi in BANDS]
            + BED_HEADER
        )
        for r in rows:
            w.writerow([r[c] for c in cols] + r["bands"] + [r[c] for c in BED_COLS])
    # per point: n, mean, s.d.
    groups = {}
    for r in rows:
        groups.setdefault((r["height_m"], r["lateral"], r["width_m"]), []).append(r)
    lines = [
        "| H (mm) | sides | W (mm) | W/R̃ | n | k (fit) | k_win (x 1.0–2.5) | F_bottom at h 20–25 mm (N) | breakpoints on the bound |",
        "|---|---|---|---|---|---|---|---|---|",
    ]

    for (h, lat, wid), g in sorted(groups.items()):
        lines.append(
            f"| {h * 1e3:.0f} | {lat} | {wid * 1e3:.0f} | {wid / 0.010:.0f} | {len(g)} | "
            f"{mean_sd([r['k'] for r in g], '{:.2f}')} | {mean_sd([r['k_win'] for r in g], '{:.2f}')} | "
            f"{mean_sd([r['f_deep_n'] for r in g], '{:.3f}')} | {sum(1 for r in g if r['at_bound'])}/{len(g)} |"
        )
    open(os.path.join(out, "window.md"), "w").write("\n".join(lines) + "\n")
    print("\n".join(lines))
    reference(rows, groups, out)


def by_side(rows, value):
    """value(row) of the walled rows and of the periodic ones, as two lists."""
    return ([value(r) for r in rows if r["lateral"] == "walls"],
            [value(r) for r in rows if r["lateral"] == "periodic"])


def welch(a, b):
    """Welch's test of the mean of a against the mean of b: (t, degrees of freedom, two-sided
    p), or None with fewer than 2 in either."""
    if len(a) < 2 or len(b) < 2:
        return None
    va, vb = statistics.variance(a) / len(a), statistics.variance(b) / len(b)
    t = (statistics.mean(a) - statistics.mean(b)) / math.sqrt(va + vb)
    df = (va + vb) ** 2 / (va * va / (len(a) - 1) + vb * vb / (len(b) - 1))
    return t, df, two_sided_p(t, df)


def two_sided_p(t, df, steps=4000):
    """P(|T| > |t|) for Student's t with df degrees of freedom (Simpson's rule on the density
    from 0 to |t|)."""
    c = math.exp(math.lgamma((df + 1) / 2) - math.lgamma(df / 2)) / math.sqrt(df * math.pi)
    pdf = lambda x: c * (1 + x * x / df) ** (-(df + 1) / 2)
    x1, h = abs(t), abs(t) / steps
    if x1 == 0:
        return 1.0
    area = pdf(0) + pdf(x1) + sum((4 if i % 2 else 2) * pdf(i * h) for i in range(1, steps))
    return max(0.0, 1 - 2 * area * h / 3)


def reference(rows, groups, out):
    """docs/confinement/reference.md: the wide-box reference and every point against it."""
    ref = [r for r in rows if abs(r["height_m"] - 0.060) < 1e-9 and r["width_m"] >= REF_WIDTH - 1e-9]
    if len(ref) < 2:
        return
    lines = []
    for name, key in (("F_deep (N)", "f_deep_n"), ("k_win", "k_win")):
        v = [r[key] for r in ref]
        m, sd = statistics.mean(v), statistics.stdev(v)
        lines.append(
            f"- {name}: mean {m:.4g}, s.d. {100 * sd / m:.1f}%, standard error "
            f"{100 * sd / m / math.sqrt(len(v)):.1f}% ({len(v)} runs)"
        )
    # the two sides of the reference against each other: does the side boundary itself
    # move the wide-box value? And without the widest box, whether one width carries it.
    widest = max(r["width_m"] for r in ref)
    subsets = (
        ("within the reference", ref),
        (
            f"within the reference without W/R̃ {widest / 0.010:.0f}",
            [r for r in ref if r["width_m"] < widest - 1e-9],
        ),
    )
    for where, rs in subsets:
        for name, key in (("F_deep", "f_deep_n"), ("k_win", "k_win")):
            walls, periodic = by_side(rs, lambda r: r[key])
            w = welch(walls, periodic)
            if w is not None:
                lines.append(
                    f"- {name}, walls ({len(walls)} runs) against periodic sides ({len(periodic)} runs) "
                    f"{where}: {100 * (statistics.mean(walls) / statistics.mean(periodic) - 1):+.1f}%, "
                    f"Welch t {w[0]:+.1f} ({w[1]:.1f}), p {w[2]:.2g}"
                )
    # the beds themselves, side against side: a difference in the bed would move the force
    # at every width alike, one of the box at the narrow widths first
    for col, name, scale, fmt in (
        ("pours", "pours", 1, "{:.2f}"),
        ("fill_height_m", "fill height (mm)", 1e3, "{:.2f}"),
        ("surface_z_m", "surface under the intruder (mm)", 1e3, "{:.2f}"),
        ("solid_fraction", "interior solid fraction", 1, "{:.4f}"),
    ):
        walls, periodic = by_side(ref, lambda r: scale * r[col])
        w = welch(walls, periodic)
        lines.append(
            f"- bed {name}: walls {mean_sd(walls, fmt)}, periodic sides {mean_sd(periodic, fmt)}"
            + (f", Welch t {w[0]:+.1f} ({w[1]:.1f}), p {w[2]:.2g}" if w is not None else "")
        )
    ref_bands = [statistics.mean(r["bands"][i] for r in ref) for i in range(len(BANDS))]
    lines += [
        "",
        "| H (mm) | sides | W/R̃ | n | F_deep vs reference | Welch t (df), p | k_win vs reference | Welch t (df), p | "
        + " | ".join(f"F_bottom h {lo * 1e3:.0f}–{hi * 1e3:.0f} mm" for lo, hi in BANDS)
        + " |",
        "|---|---|---|---|---|---|---|---|" + "---|" * len(BANDS),
    ]

    def rel(vals, against):
        return f"{100 * (statistics.mean(vals) / against - 1):+.0f}%"

    ref_f = [r["f_deep_n"] for r in ref]
    ref_k = [r["k_win"] for r in ref]
    for (h, lat, wid), g in sorted(groups.items()):
        f, k = [r["f_deep_n"] for r in g], [r["k_win"] for r in g]
        tf, tk = welch(f, ref_f), welch(k, ref_k)
        show = lambda w: "—" if w is None else f"{w[0]:+.1f} ({w[1]:.1f}), {w[2]:.2g}"
        bands = [rel([r["bands"][i] for r in g], ref_bands[i]) for i in range(len(BANDS))]
        lines.append(
            f"| {h * 1e3:.0f} | {lat} | {wid / 0.010:.0f} | {len(g)} | "
            f"{rel(f, statistics.mean(ref_f))} | {show(tf)} | {rel(k, statistics.mean(ref_k))} | {show(tk)} | "
            + " | ".join(bands)
            + " |"
        )
    text = (
        "# The wide-box reference and every point against it\n\n"
        "Written by `studies/confinement_window.py` from studies/confinement/results.sql. The "
        "reference is every run at H = 60 mm with W/R̃ ≥ 10, walls and periodic sides together "
        "(points at W/R̃ ≥ 10 are compared with a reference that contains them). t is Welch's t "
        "of the point's mean against the reference's, df its Welch–Satterthwaite degrees of "
        "freedom and p the two-sided probability of a |t| as large if the point's mean were the "
        "reference's: with 2 or 3 seeds the degrees of freedom are few, and a large t can still "
        "be chance.\n\n" + "\n".join(lines) + "\n"
    )
    open(os.path.join(out, "reference.md"), "w").write(text)


if __name__ == "__main__":
    main()
