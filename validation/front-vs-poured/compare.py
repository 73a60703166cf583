#!/usr/bin/env python3
"""The bench penetration on beds placed by the advancing front against the same point on
poured beds (validation/front-vs-poured/README.md).

Front: the runs in this folder (front-seedN/, `demsweep run` of front-seedN.toml, with the
fit.json it writes). Poured: the confinement study's periodic W/R~ = 8 runs at H = 60 mm
(studies/confinement/results.sql, seeds 1-6), the same spec but for the preparation. Both are
measured as docs/confinement.md measures (studies/confinement_window.py): k (the primary slope
of `demsweep fit`, fit version 2, refitted from each curve), k (two-segment), k_win (x = 1.0-2.5), F_deep (h 20-25 mm) and the band means; the interior solid fraction
from each bed's report. Writes README-table.md here and prints it.

usage: validation/front-vs-poured/compare.py
"""
import glob
import json
import os
import statistics
import subprocess
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "..", "studies"))
import confinement_window as cw  # noqa: E402

WIDTH, HEIGHT, LATERAL = 0.08, 0.060, "periodic"
R = 0.010  # intruder radius, m


DS = os.environ.get("DS", os.path.join(HERE, "..", "..", "target", "release", "demsweep"))


def primary_k(curve_text, spec, phi):
    """The primary slope of `demsweep fit` on a curve (today's estimators)."""
    with tempfile.TemporaryDirectory() as d:
        open(os.path.join(d, "curve.csv"), "w").write(curve_text)
        json.dump(spec, open(os.path.join(d, "spec.json"), "w"))
        out = subprocess.run([DS, "fit", os.path.join(d, "curve.csv"), "--spec", os.path.join(d, "spec.json"),
                              "--solid-fraction", str(phi)], capture_output=True, text=True).stdout
    return (json.loads(out).get("deep") or {}).get("k")


def front_rows():
    rows = []
    for spec in sorted(glob.glob(os.path.join(HERE, "front-seed*.toml"))):
        out = spec[: -len(".toml")]
        curve = os.path.join(out, "curve.csv")
        if not os.path.exists(curve):
            continue
        run = json.load(open(os.path.join(out, "run.json")))
        rho = json.load(open(os.path.join(out, "spec.json")))["material"]["density"]
        fit = json.load(open(os.path.join(out, "fit.json")))
        spec_json = json.load(open(os.path.join(out, "spec.json")))
        rows.append({
            "seed": int(out.rsplit("seed", 1)[1]),
            "phi": run["solid_fraction"],
            "k": primary_k(open(curve).read(), spec_json, run["solid_fraction"]),
            "k2": fit.get("slope"),
            **cw.curve_measures(open(curve).read(), rho, R),
        })
    return rows


def poured_rows():
    path = os.path.join(HERE, "..", "..", "studies", "confinement", "results.sql")
    rows = []
    for spec, m, f, text in cw.finished(path):
        bed = spec["bed"]
        if (bed["width"], bed["height"], bed.get("lateral", "walls")) != (WIDTH, HEIGHT, LATERAL):
            continue
        if spec["intruder"]["radius"] != R:
            continue
        rows.append({
            "seed": bed["seed"],
            "phi": m["bed"]["solid_fraction"],
            "k": primary_k(text, spec, m["solid_fraction"]),
            "k2": f.get("slope"),
            **cw.curve_measures(text, spec["material"]["density"], R),
        })
    return sorted(rows, key=lambda r: r["seed"])


def main():
    front, poured = front_rows(), poured_rows()
    lines = [
        "| bed | n | interior φ | k (primary) | k (two-segment) | k_win (x 1.0–2.5) | F_deep (N, h 20–25 mm) | "
        + " | ".join(f"F_bottom h {lo * 1e3:.0f}–{hi * 1e3:.0f} mm (N)" for lo, hi in cw.BANDS) + " |",
        "|---" * (7 + len(cw.BANDS)) + "|",
    ]
    for name, rows in [("poured", poured), ("front", front)]:
        if not rows:
            continue
        lines.append(
            f"| {name} (seeds {', '.join(str(r['seed']) for r in rows)}) | {len(rows)} | "
            f"{cw.mean_sd([r['phi'] for r in rows], '{:.4f}')} | {cw.mean_sd([r['k'] for r in rows], '{:.2f}')} | {cw.mean_sd([r['k2'] for r in rows], '{:.2f}')} | "
            f"{cw.mean_sd([r['k_win'] for r in rows], '{:.2f}')} | {cw.mean_sd([r['f_deep_n'] for r in rows], '{:.3f}')} | "
            + " | ".join(cw.mean_sd([r["bands"][b] for r in rows], "{:.3f}") for b in range(len(cw.BANDS)))
            + " |"
        )
    if front and poured:
        lines.append("")
        for key, label in [("f_deep_n", "F_deep"), ("k_win", "k_win"), ("k", "k (primary)"),
                           ("k2", "k (two-segment)"), ("phi", "interior φ")]:
            a, b = [r[key] for r in front], [r[key] for r in poured]
            rel = statistics.mean(a) / statistics.mean(b) - 1
            test = cw.welch(a, b)
            tail = f" (Welch t {test[0]:+.2f}, {test[1]:.1f} d.f., p {test[2]:.2g})" if test else ""
            lines.append(f"- {label}: front {rel * 100:+.1f}% against poured{tail}")
        lines.append("")
        lines.append("Per run:")
        lines.append("")
        lines.append("| bed | seed | interior φ | k (primary) | k (two-segment) | k_win | F_deep (N) |")
        lines.append("|---|---|---|---|---|---|---|")
        for name, rows in [("poured", poured), ("front", front)]:
            for r in rows:
                lines.append(f"| {name} | {r['seed']} | {r['phi']:.4f} | {r['k']:.2f} | {r['k2']:.2f} | "
                             f"{r['k_win']:.2f} | {r['f_deep_n']:.3f} |")
    text = "\n".join(lines) + "\n"
    open(os.path.join(HERE, "README-table.md"), "w").write(text)
    print(text, end="")


if __name__ == "__main__":
    main()
