#!/usr/bin/env python3
"""Case (a) diagnostics, tabulated: depth-band means of the vertical forces on the intruder
(N) for demsweep and three LIGGGHTS variants of the same packing, at equal h.

  validation/diagnose_a_report.py   (after validation/diagnose_a.sh)

Columns: F_total,z (the whole intruder), F_bottom; rows: 5 mm depth bands. The variants:
  liggghts                   case a: three meshes, restarted from the pour (springs loaded)
  liggghts_one_mesh          one closed mesh: a rim grain has one contact, not two
  liggghts_unloaded_springs  started from demsweep's relaxed copy of the dump (read_data),
                             every tangential spring unloaded, as demsweep starts
"""
import csv
import os
import sys

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results", "a_same_packing", "seed1")
RUNS = ["demsweep", "liggghts", "liggghts_one_mesh", "liggghts_unloaded_springs"]
BANDS = [(0, 5), (5, 10), (10, 15), (15, 20), (20, 25)]


def curve(name):
    path = os.path.join(ROOT, name, "curve.csv")
    if not os.path.exists(path):
        return None
    with open(path) as f:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


def band_mean(rows, column, band):
    lo, hi = band
    vals = [r[column] for r in rows
            if lo <= round(r["depth_m"] * 1e3, 9) < hi or (hi == 25 and round(r["depth_m"] * 1e3, 9) == 25)]
    vals = [v for v in vals if v == v]  # drop nan
    return sum(vals) / len(vals) if vals else float("nan")


def main():
    curves = {n: curve(n) for n in RUNS}
    missing = [n for n, c in curves.items() if c is None]
    if missing:
        print("missing curve.csv for: " + ", ".join(missing), file=sys.stderr)
    have = [n for n in RUNS if curves[n] is not None]
    for column, title in [("f_total_z_n", "F_total,z"), ("f_bottom_n", "F_bottom")]:
        print(f"\n{title} (N), band means at equal h; in brackets demsweep against each\n")
        print("| band (mm) | " + " | ".join(have) + " |")
        print("|---|" + "---|" * len(have))
        for band in BANDS:
            d = band_mean(curves["demsweep"], column, band) if curves["demsweep"] else float("nan")
            cells = []
            for n in have:
                v = band_mean(curves[n], column, band)
                if n == "demsweep" or not (v == v and v != 0):
                    cells.append(f"{v:.3f}")
                else:
                    cells.append(f"{v:.3f} ({100 * (d / v - 1):+.1f}%)")
            print(f"| {band[0]}–{band[1]} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
