#!/usr/bin/env python3
"""The grain-scale study's comparison (docs/grain-scale.md): per friction value, k and K of
the coarse bed (jobs/grain-scale.toml) against the precision study's runs of the same μ and
seeds, with the difference of the mean K, its standard error and Welch's two-sided p.

Usage: studies/grain_scale_compare.py COARSE.csv REFERENCE.csv   (`demsweep table k-mu
--format csv` of each sweep). Pure Python, no packages.
"""

import csv
import math
import sys

from tstats import two_sided_p


def rows(path):
    with open(path) as f:
        return {float(r["mu_pp [1]"]): r for r in csv.DictReader(f) if r["series"] == "all"}


def main():
    coarse, ref = rows(sys.argv[1]), rows(sys.argv[2])
    print("| μ_pp | R̃/d_mean 3.08 (reference): n, k ± s.d., K ± s.d. | R̃/d_mean 2.05 (coarse): "
          "n, k ± s.d., K ± s.d. | k coarse / reference | ΔK ± s.e. | Welch p |")
    print("|---|---|---|---|---|---|")
    for mu in sorted(set(coarse) & set(ref)):
        c, r = coarse[mu], ref[mu]
        nc, nr = int(c["n_fitted"]), int(r["n_fitted"])
        kc, kr = float(c["k_mean [1]"]), float(r["k_mean [1]"])
        Kc, Kr = float(c["K_mean [1]"]), float(r["K_mean [1]"])
        sc, sr = float(c["K_std [1]"]), float(r["K_std [1]"])
        vc, vr = sc * sc / nc, sr * sr / nr
        se = math.sqrt(vc + vr)
        df = (vc + vr) ** 2 / (vc * vc / (nc - 1) + vr * vr / (nr - 1))
        p = two_sided_p((Kc - Kr) / se, df)
        print(f"| {mu:g} | {nr}, {kr:.2f} ± {float(r['k_std [1]']):.2f}, {Kr:.3f} ± {sr:.3f} "
              f"| {nc}, {kc:.2f} ± {float(c['k_std [1]']):.2f}, {Kc:.3f} ± {sc:.3f} "
              f"| {kc / kr:.3f} | {Kc - Kr:+.3f} ± {se:.3f} | {p:.3f} |")


if __name__ == "__main__":
    main()
