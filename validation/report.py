#!/usr/bin/env python3
"""Cross-code validation report: demsweep against LIGGGHTS 3.8.

Usage
-----
    python3 validation/report.py validation/results \\
        --out docs/validation.md --figures docs/validation/ \\
        [--radius 0.010] [--height 0.025] [--density 1500] [--dmean 0.00325]

Input layout
------------
    <results>/<case>/<point>/<code>/{curve.csv, fit.json, meta.json}

    case   a_same_packing  points seed1            both codes penetrate the SAME
                                                   packing (poured by LIGGGHTS)
           b_poured        points seed1..seed3     each code's own poured bed
           c_friction      points mu0.2, mu0.5, mu0.8  (friction_pp), own beds
    code   demsweep | liggghts

    curve.csv  header depth_m,f_bottom_n,f_lat_normal_n,f_lat_tangential_n,
               f_lateral_z_n,f_total_z_n,f_rim_z_n; one row per 0.25 mm window of travel;
               depth_m = depth of the intruder's bottom face below the free
               surface z_s (m, negative before contact); forces ON the intruder
               (N, z up = resisting); `nan` is accepted anywhere.
    fit.json   output of `demsweep fit` (slope, k_lg, h0_m, h0_over_r,
               r2_second, breakpoint_at_bound) or {"error": "..."}.
    meta.json  zs_m, solid_fraction, grains, wall_weight_share, fill_height_m,
               wall_s, code, version.

Output
------
    --out      one Markdown file: inventory, criteria summary, then per case the
               depth-band tables (at equal depth h and at equal intruder
               position measured from the LIGGGHTS surface), fits, beds,
               figures and the PASS/FAIL line of the case's criterion.
    --figures  hand-written SVG files (640x420), embedded in the Markdown by a
               link relative to the Markdown file.

Missing folders or files and unfittable curves never stop the report: the
values show as "—" and the criterion reads INCOMPLETE (never PASS) unless an
evaluated number already fails it, in which case it reads FAIL.

Plain Python 3 standard library only.
"""

import argparse
import csv
import html
import json
import math
import os
import shlex
import statistics
import sys

CODES = ("demsweep", "liggghts")
CODE_LABEL = {"demsweep": "demsweep", "liggghts": "LIGGGHTS"}
CASES = {
    "a_same_packing": ["seed1"],
    "b_poured": ["seed1", "seed2", "seed3"],
    "c_friction": ["mu0.2", "mu0.5", "mu0.8"],
}
CASE_TITLE = {
    "a_same_packing": "Case a — same packing (poured by LIGGGHTS)",
    "b_poured": "Case b — each code's own poured beds",
    "c_friction": "Case c — inter-particle friction μ",
}
CURVE_HEADER = [
    "depth_m",
    "f_bottom_n",
    "f_lat_normal_n",
    "f_lat_tangential_n",
    "f_lateral_z_n",
    "f_total_z_n",
    "f_rim_z_n",
]
# (lower mm, upper mm, upper bound included)
BANDS_MM = [(0, 5, False), (5, 10, False), (10, 15, False), (15, 20, False), (20, 25, True)]
DEEP_BAND = len(BANDS_MM) - 1
QUANTITIES = [
    ("f_bottom_n", "F_bottom"),
    ("f_lateral_z_n", "F_lateral,z"),
    ("f_total_z_n", "F_total,z"),
    ("f_rim_z_n", "F_rim,z"),
]
TOL_A = 0.05
TOL_B = 0.10
TREND_FACTOR = 2.0
MU_REF = 0.5

DASH = "—"
PALETTE = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#17becf"]
CODE_COLOUR = {"demsweep": "#1f77b4", "liggghts": "#d62728"}


# --------------------------------------------------------------------------
# Small numeric helpers
# --------------------------------------------------------------------------


def read_text(path):
    """The text of an optional hand-written part of the report ('' when it is missing)."""
    try:
        with open(path) as f:
            return f.read().strip()
    except OSError:
        return ""


def finite(x):
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def num(x):
    """A finite float or None (accepts numbers and numeric strings)."""
    if isinstance(x, bool) or x is None:
        return None
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def mean(values):
    vals = [v for v in values if finite(v)]
    return sum(vals) / len(vals) if vals else None


def stdev(values):
    vals = [v for v in values if finite(v)]
    return statistics.stdev(vals) if len(vals) >= 2 else None


def rel_diff(d, l):
    """(d - l) / l as a fraction, or None."""
    if not finite(d) or not finite(l) or l == 0:
        return None
    return (d - l) / l


def sign(x):
    return (x > 0) - (x < 0)


class Stat:
    """A mean with optional s.d. and the number of values behind it."""

    def __init__(self, mean_, sd=None, n=0):
        self.mean = mean_
        self.sd = sd
        self.n = n

    @classmethod
    def of(cls, values):
        vals = [v for v in values if finite(v)]
        return cls(mean(vals), stdev(vals), len(vals))


# --------------------------------------------------------------------------
# Formatting
# --------------------------------------------------------------------------


def fmt(x, spec=".4g"):
    return format(x, spec) if finite(x) else DASH


def fmt_pct(frac, spec="+.1f"):
    return format(100.0 * frac, spec) + " %" if finite(frac) else DASH


def fmt_pm(stat, spec=".4g"):
    if stat is None or not finite(stat.mean):
        return DASH
    if finite(stat.sd):
        return f"{format(stat.mean, spec)} ± {format(stat.sd, spec)}"
    return format(stat.mean, spec)


def fmt_mm(m, spec=".2f"):
    return format(m * 1e3, spec) if finite(m) else DASH


def md_escape(text):
    return str(text).replace("|", "\\|").replace("\n", " ").strip()


def md_table(header, rows):
    out = ["| " + " | ".join(md_escape(h) for h in header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    for r in rows:
        out.append("| " + " | ".join(md_escape(c) for c in r) + " |")
    return "\n".join(out)


def band_label(band):
    lo, hi, closed = band
    return f"[{lo}, {hi}{']' if closed else ')'} mm"


# --------------------------------------------------------------------------
# Loading
# --------------------------------------------------------------------------


class Run:
    """One <case>/<point>/<code> folder. Missing parts are None; problems lists why."""

    def __init__(self, case, point, code, path):
        self.case, self.point, self.code, self.path = case, point, code, path
        self.exists = os.path.isdir(path)
        self.curve = None  # dict column -> list of floats (nan allowed)
        self.fit = None  # dict (may hold "error")
        self.meta = None  # dict
        self.problems = []
        if self.exists:
            self._load_curve()
            self.fit = self._load_json("fit.json")
            self.meta = self._load_json("meta.json")

    def _load_curve(self):
        path = os.path.join(self.path, "curve.csv")
        if not os.path.isfile(path):
            self.problems.append("curve.csv missing")
            return
        try:
            with open(path, newline="") as fh:
                reader = csv.reader(fh)
                header = [h.strip() for h in next(reader, [])]
                if header != CURVE_HEADER:
                    self.problems.append(f"curve.csv header unexpected: {','.join(header)}")
                missing = [c for c in ("depth_m",) + tuple(q for q, _ in QUANTITIES) if c not in header]
                if missing:
                    self.problems.append(f"curve.csv lacks {', '.join(missing)}")
                    return
                cols = {h: [] for h in header}
                for row in reader:
                    if not row or all(not c.strip() for c in row):
                        continue
                    for h, cell in zip(header, row + [""] * (len(header) - len(row))):
                        try:
                            cols[h].append(float(cell))
                        except ValueError:
                            cols[h].append(float("nan"))
        except (OSError, UnicodeDecodeError, csv.Error) as e:
            self.problems.append(f"curve.csv unreadable: {e}")
            return
        if not cols["depth_m"]:
            self.problems.append("curve.csv has no rows")
            return
        self.curve = cols

    def _load_json(self, name):
        path = os.path.join(self.path, name)
        if not os.path.isfile(path):
            self.problems.append(f"{name} missing")
            return None
        try:
            with open(path) as fh:
                data = json.load(fh)
        except (OSError, ValueError) as e:
            self.problems.append(f"{name} unreadable: {e}")
            return None
        if not isinstance(data, dict):
            self.problems.append(f"{name} is not a JSON object")
            return None
        return data

    # -- convenient accessors -------------------------------------------------

    def meta_value(self, key):
        return num(self.meta.get(key)) if self.meta else None

    @property
    def zs(self):
        return self.meta_value("zs_m")

    @property
    def fit_error(self):
        if self.fit is None:
            return None
        if "error" in self.fit:
            return str(self.fit["error"])
        return None

    def fit_value(self, key):
        if self.fit is None or self.fit_error is not None:
            return None
        return num(self.fit.get(key))

    @property
    def k(self):
        """The primary slope (fit version 2: least squares over the deep window)."""
        if self.fit is None or self.fit_error is not None:
            return None
        return num((self.fit.get("deep") or {}).get("k"))

    @property
    def k_two_segment(self):
        return self.fit_value("slope")

    def h0_log(self, key):
        """A field of the paper-definition h0 (two lines in (x, lg F*), from first contact)."""
        if self.fit is None or self.fit_error is not None:
            return None
        return num((self.fit.get("h0_log") or {}).get(key))


def load_results(root):
    """{case: {point: {code: Run}}}: the expected points plus any extra found on disk."""
    data = {}
    for case, expected in CASES.items():
        points = list(expected)
        case_dir = os.path.join(root, case)
        if os.path.isdir(case_dir):
            for p in sorted(os.listdir(case_dir)):
                if os.path.isdir(os.path.join(case_dir, p)) and p not in points:
                    points.append(p)
        if case == "c_friction":
            points.sort(key=lambda p: (mu_of(p) is None, mu_of(p) or 0.0, p))
        data[case] = {
            p: {c: Run(case, p, c, os.path.join(case_dir, p, c)) for c in CODES} for p in points
        }
    return data


def mu_of(point):
    if point.startswith("mu"):
        return num(point[2:])
    return None


# --------------------------------------------------------------------------
# Band statistics
# --------------------------------------------------------------------------


def in_band(h_mm, band):
    lo, hi, closed = band
    h_mm = round(h_mm, 9)  # 0.025 m * 1e3 must land on 25 mm, not 25.000000000000004
    return lo <= h_mm < hi or (closed and h_mm == hi)


def point_bands(run, shift_m=0.0):
    """{quantity: [Stat per band]} of one run, depth taken as depth_m + shift_m.

    shift_m = zs_liggghts - zs_code turns the depth below the code's own surface
    into the depth below the LIGGGHTS surface (equal intruder position)."""
    if run is None or run.curve is None or not finite(shift_m):
        return None
    depth_mm = [(d + shift_m) * 1e3 for d in run.curve["depth_m"]]
    out = {}
    for q, _ in QUANTITIES:
        vals = run.curve[q]
        out[q] = [
            Stat.of([v for h, v in zip(depth_mm, vals) if finite(h) and in_band(h, b)])
            for b in BANDS_MM
        ]
    return out


def position_shift(run, lig):
    """Shift that puts run's depth on the LIGGGHTS surface: zs_lig - zs_run."""
    if run is None or lig is None or run.zs is None or lig.zs is None:
        return None
    return lig.zs - run.zs


def seed_mean_bands(bands_list):
    """Average per-point band means over points: {q: [Stat(mean, sd, n) per band]}."""
    bands_list = [b for b in bands_list if b is not None]
    if not bands_list:
        return None
    return {
        q: [Stat.of([b[q][i].mean for b in bands_list]) for i in range(len(BANDS_MM))]
        for q, _ in QUANTITIES
    }


# --------------------------------------------------------------------------
# Criteria
# --------------------------------------------------------------------------


class Verdict:
    def __init__(self, name, verdict, details):
        self.name, self.verdict, self.details = name, verdict, details

    def line(self):
        return f"**Criterion {self.name}: {self.verdict}** — {self.details}"


def combine(checks):
    """checks: list of True/False/None (None = could not evaluate)."""
    if any(c is False for c in checks):
        return "FAIL"
    if not checks or any(c is None for c in checks):
        return "INCOMPLETE"
    return "PASS"


def within(frac, tol):
    return None if not finite(frac) else abs(frac) <= tol


def band_criterion(name, bands_d, bands_l, k_d, k_l, tol, what):
    """Every band of F_total,z and F_bottom and k within tol."""
    checks, parts = [], []
    for q, label in (("f_total_z_n", "F_total,z"), ("f_bottom_n", "F_bottom")):
        diffs = []
        for i in range(len(BANDS_MM)):
            d = bands_d[q][i].mean if bands_d else None
            l = bands_l[q][i].mean if bands_l else None
            r = rel_diff(d, l)
            checks.append(within(r, tol))
            diffs.append(fmt_pct(r))
        parts.append(f"{label} {what}: {', '.join(diffs)}")
    rk = rel_diff(k_d, k_l)
    checks.append(within(rk, tol))
    parts.append(f"k: {fmt_pct(rk)}")
    details = "; ".join(parts) + f" (limit ±{tol * 100:.0f} %)"
    return Verdict(name, combine(checks), details)


def trend_check(cd, cl):
    """Same sign and sizes within TREND_FACTOR. Returns (same_sign, ratio, ok)."""
    if not finite(cd) or not finite(cl):
        return None, None, None
    same = sign(cd) == sign(cl)
    if cd == 0 and cl == 0:
        return True, 1.0, True
    if cd == 0 or cl == 0:
        return same, None, False
    ratio = abs(cd) / abs(cl)
    ok = same and (1.0 / TREND_FACTOR) <= ratio <= TREND_FACTOR
    return same, ratio, ok


# --------------------------------------------------------------------------
# Markdown pieces (one function per table)
# --------------------------------------------------------------------------


def table_band_comparison(bands_d, bands_l, with_sd=False):
    """Band means of both codes for the three quantities, with (d - l)/l."""
    header = ["band", "n rows (d / l)" if not with_sd else "seeds (d / l)"]
    for _, label in QUANTITIES:
        header += [f"{label} demsweep (N)", f"{label} LIGGGHTS (N)", "Δ"]
    rows = []
    for i, b in enumerate(BANDS_MM):
        nd = bands_d[QUANTITIES[0][0]][i].n if bands_d else 0
        nl = bands_l[QUANTITIES[0][0]][i].n if bands_l else 0
        row = [band_label(b), f"{nd} / {nl}"]
        for q, _ in QUANTITIES:
            sd = bands_d[q][i] if bands_d else None
            sl = bands_l[q][i] if bands_l else None
            if with_sd:
                row += [fmt_pm(sd), fmt_pm(sl)]
            else:
                row += [fmt(sd.mean if sd else None), fmt(sl.mean if sl else None)]
            row.append(fmt_pct(rel_diff(sd.mean if sd else None, sl.mean if sl else None)))
        rows.append(row)
    return md_table(header, rows)


def table_surfaces(pairs):
    """pairs: [(point, demsweep Run, liggghts Run)] -> zs of each code and offset."""
    rows = []
    for point, d, l in pairs:
        zd, zl = d.zs, l.zs
        off = zd - zl if zd is not None and zl is not None else None
        rows.append([point, fmt_mm(zd, ".3f"), fmt_mm(zl, ".3f"), fmt_mm(off, "+.3f")])
    return md_table(["point", "z_s demsweep (mm)", "z_s LIGGGHTS (mm)", "offset d − l (mm)"], rows)


def fit_cells(run, args):
    """k (primary), lg k, k (two-segment), h0/R paper definition, h0 (mm), h0/R, h0/d,
    R² (2nd), at bound (the two-segment breakpoint's), note."""
    if run is None or run.fit is None:
        return [DASH] * 9 + ["fit.json missing" if run is None or run.exists else "folder missing"]
    if run.fit_error is not None:
        return [DASH] * 9 + [f"fit error: {run.fit_error}"]
    h0 = run.fit_value("h0_m")
    h0r = run.fit_value("h0_over_r")
    note = []
    if h0r is None and h0 is not None:
        h0r = h0 / args.radius
        note.append("h0/R from --radius")
    elif h0r is not None and h0 is not None and abs(h0 / args.radius - h0r) > 0.01 * abs(h0r) + 1e-12:
        note.append(f"h0_m/--radius = {h0 / args.radius:.3f} ≠ h0_over_r")
    at_bound = run.fit.get("breakpoint_at_bound")
    if at_bound is True:
        note.append("breakpoint at search bound")
    k = run.k
    paper_h0 = run.h0_log("h0_over_r")
    if (run.fit.get("h0_log") or {}).get("at_bound"):
        paper_h0 = None
    return [
        fmt(k),
        fmt(math.log10(k) if k is not None and k > 0 else None, ".4f"),
        fmt(run.k_two_segment),
        fmt(paper_h0, ".3f"),
        fmt_mm(h0, ".2f"),
        fmt(h0r, ".3f"),
        fmt(h0 / args.dmean if h0 is not None else None, ".2f"),
        fmt(run.fit_value("r2_second"), ".4f"),
        {True: "yes", False: "no"}.get(at_bound, DASH),
        "; ".join(note),
    ]


def table_fits(pairs, args):
    header = ["point", "code", "k (primary)", "lg k", "k (two-segment)", "h0/R (paper)",
              "h0 (mm, two-segment)", "h0/R", "h0/d", "R² 2nd", "at bound", "note"]
    rows = []
    for point, d, l in pairs:
        for run in (d, l):
            rows.append([point, CODE_LABEL[run.code]] + fit_cells(run, args))
    return md_table(header, rows)


def table_k_diff(pairs):
    rows = []
    for point, d, l in pairs:
        rows.append([point, fmt(d.k), fmt(l.k), fmt_pct(rel_diff(d.k, l.k))])
    return md_table(["point", "k demsweep", "k LIGGGHTS", "Δk (d − l)/l"], rows)


def bed_cells(run):
    if run is None or run.meta is None:
        return [DASH] * 6
    share = run.meta_value("wall_weight_share")
    version = run.meta.get("version")
    return [
        fmt(run.meta_value("solid_fraction"), ".4f"),
        fmt(run.meta_value("grains"), ".0f"),
        fmt(share, ".3f"),
        fmt_mm(run.meta_value("fill_height_m"), ".2f"),
        fmt(run.meta_value("wall_s"), ".0f"),
        str(version) if version is not None else DASH,
    ]


def table_beds(pairs):
    header = ["point", "code", "φ", "grains", "wall share", "fill (mm)", "wall s", "version"]
    rows = []
    for point, d, l in pairs:
        for run in (d, l):
            rows.append([point, CODE_LABEL[run.code]] + bed_cells(run))
    return md_table(header, rows)


def table_seed_summary(pairs):
    """Mean ± s.d. over points of k, h0, φ, grains, wall share per code."""
    rows = []
    stats = {}
    for code_i, code in enumerate(CODES):
        runs = [p[1 + code_i] for p in pairs]
        s = {
            "k": Stat.of([r.k for r in runs]),
            "h0": Stat.of([r.fit_value("h0_m") * 1e3 if r.fit_value("h0_m") is not None else None for r in runs]),
            "phi": Stat.of([r.meta_value("solid_fraction") for r in runs]),
            "grains": Stat.of([r.meta_value("grains") for r in runs]),
            "share": Stat.of([r.meta_value("wall_weight_share") for r in runs]),
        }
        stats[code] = s
        rows.append(
            [
                CODE_LABEL[code],
                str(s["k"].n),
                fmt_pm(s["k"]),
                fmt_pm(s["h0"], ".3g"),
                fmt_pm(s["phi"], ".4f"),
                fmt_pm(s["grains"], ".0f"),
                fmt_pm(s["share"], ".3f"),
            ]
        )
    rows.append(
        [
            "Δ of means (d − l)/l",
            "",
            fmt_pct(rel_diff(stats["demsweep"]["k"].mean, stats["liggghts"]["k"].mean)),
            fmt_pct(rel_diff(stats["demsweep"]["h0"].mean, stats["liggghts"]["h0"].mean)),
            fmt_pct(rel_diff(stats["demsweep"]["phi"].mean, stats["liggghts"]["phi"].mean)),
            fmt_pct(rel_diff(stats["demsweep"]["grains"].mean, stats["liggghts"]["grains"].mean)),
            fmt_pct(rel_diff(stats["demsweep"]["share"].mean, stats["liggghts"]["share"].mean)),
        ]
    )
    header = ["code", "fits", "k", "h0 (mm)", "φ", "grains", "wall share"]
    return md_table(header, rows), stats


# --------------------------------------------------------------------------
# SVG figures
# --------------------------------------------------------------------------


def axis_range(lo, hi, pad_lo=0.0, pad_hi=0.0):
    """The data range [lo, hi], widened by fractions of the span (never empty)."""
    if not (finite(lo) and finite(hi)):
        lo, hi = 0.0, 1.0
    if hi <= lo:
        pad = abs(lo) * 0.1 or 1.0
        lo, hi = lo - pad, hi + pad
    span = hi - lo
    return lo - pad_lo * span, hi + pad_hi * span


def nice_ticks(lo, hi, target=6):
    """Round tick values (1, 2, 2.5, 5 x 10^n steps) lying inside [lo, hi]."""
    raw = (hi - lo) / max(target - 1, 1)
    mag = 10 ** math.floor(math.log10(raw))
    step = min((m * mag for m in (1, 2, 2.5, 5, 10)), key=lambda st: abs(math.log(st / raw)))
    ticks, t = [], math.ceil(lo / step - 1e-9) * step
    while t <= hi + step * 1e-9:
        ticks.append(0.0 if abs(t) < step * 1e-9 else t)
        t += step
    return ticks, step


def tick_text(v, step):
    decimals = max(0, -int(math.floor(math.log10(step) + 1e-9))) if step < 1 else 0
    if step < 1 and abs(step * 10 ** decimals - round(step * 10 ** decimals)) > 1e-6:
        decimals += 1
    return f"{v:.{decimals}f}"


def svg_plot(path, title, xlabel, ylabel, series, width=640, height=420):
    """series: [{label, colour, dashed, points [(x, y)], markers}] -> SVG file.

    Non-finite points break a line into separate polylines."""
    ml, mr, mt, mb = 72, 20, 40, 56
    pw, ph = width - ml - mr, height - mt - mb
    xs = [x for s in series for x, y in s["points"] if finite(x) and finite(y)]
    ys = [y for s in series for x, y in s["points"] if finite(x) and finite(y)]
    x0, x1 = axis_range(min(xs, default=0.0), max(xs, default=1.0), 0.02, 0.02)
    y0, y1 = axis_range(min(ys + [0.0]), max(ys, default=1.0), 0.03, 0.05)
    xt, xstep = nice_ticks(x0, x1)
    yt, ystep = nice_ticks(y0, y1)

    def sx(x):
        return ml + (x - x0) / (x1 - x0) * pw

    def sy(y):
        return mt + ph - (y - y0) / (y1 - y0) * ph

    e = html.escape
    out = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
        f'viewBox="0 0 {width} {height}" font-family="Helvetica, Arial, sans-serif" font-size="12">',
        f'<rect width="{width}" height="{height}" fill="white"/>',
        f'<text x="{width / 2:.1f}" y="24" text-anchor="middle" font-size="15">{e(title)}</text>',
    ]
    for t in xt:
        X = sx(t)
        out.append(f'<line x1="{X:.1f}" y1="{mt}" x2="{X:.1f}" y2="{mt + ph}" stroke="#e6e6e6"/>')
        out.append(f'<line x1="{X:.1f}" y1="{mt + ph}" x2="{X:.1f}" y2="{mt + ph + 5}" stroke="black"/>')
        out.append(f'<text x="{X:.1f}" y="{mt + ph + 19}" text-anchor="middle">{tick_text(t, xstep)}</text>')
    for t in yt:
        Y = sy(t)
        colour = "#b0b0b0" if t == 0 else "#e6e6e6"
        out.append(f'<line x1="{ml}" y1="{Y:.1f}" x2="{ml + pw}" y2="{Y:.1f}" stroke="{colour}"/>')
        out.append(f'<line x1="{ml - 5}" y1="{Y:.1f}" x2="{ml}" y2="{Y:.1f}" stroke="black"/>')
        out.append(f'<text x="{ml - 8}" y="{Y + 4:.1f}" text-anchor="end">{tick_text(t, ystep)}</text>')
    out.append(f'<rect x="{ml}" y="{mt}" width="{pw}" height="{ph}" fill="none" stroke="black"/>')
    out.append(f'<text x="{ml + pw / 2:.1f}" y="{height - 12}" text-anchor="middle" font-size="13">{e(xlabel)}</text>')
    out.append(
        f'<text x="18" y="{mt + ph / 2:.1f}" text-anchor="middle" font-size="13" '
        f'transform="rotate(-90 18 {mt + ph / 2:.1f})">{e(ylabel)}</text>'
    )
    if not xs:
        out.append(f'<text x="{ml + pw / 2:.1f}" y="{mt + ph / 2:.1f}" text-anchor="middle" fill="#888">no data</text>')
    for s in series:
        dash = ' stroke-dasharray="7,4"' if s.get("dashed") else ""
        segment = []
        segments = []
        for x, y in s["points"]:
            if finite(x) and finite(y):
                segment.append(f"{sx(x):.1f},{sy(y):.1f}")
            elif segment:
                segments.append(segment)
                segment = []
        if segment:
            segments.append(segment)
        for seg in segments:
            out.append(
                f'<polyline points="{" ".join(seg)}" fill="none" stroke="{s["colour"]}" '
                f'stroke-width="1.6"{dash} stroke-linejoin="round"/>'
            )
        if s.get("markers"):
            for x, y in s["points"]:
                if finite(x) and finite(y):
                    out.append(f'<circle cx="{sx(x):.1f}" cy="{sy(y):.1f}" r="3.5" fill="{s["colour"]}"/>')
    # legend, top left inside the plot
    entries = [s for s in series if s["points"]]
    if entries:
        lw = 14 + max(len(s["label"]) for s in entries) * 6.6 + 40
        lh = 8 + 17 * len(entries)
        lx, ly = ml + 10, mt + 10
        out.append(
            f'<rect x="{lx}" y="{ly}" width="{lw:.0f}" height="{lh}" fill="white" '
            f'fill-opacity="0.85" stroke="#999"/>'
        )
        for i, s in enumerate(entries):
            yy = ly + 14 + 17 * i
            dash = ' stroke-dasharray="7,4"' if s.get("dashed") else ""
            out.append(
                f'<line x1="{lx + 8}" y1="{yy - 4}" x2="{lx + 40}" y2="{yy - 4}" '
                f'stroke="{s["colour"]}" stroke-width="2"{dash}/>'
            )
            if s.get("markers"):
                out.append(f'<circle cx="{lx + 24}" cy="{yy - 4}" r="3.5" fill="{s["colour"]}"/>')
            out.append(f'<text x="{lx + 48}" y="{yy}">{e(s["label"])}</text>')
    out.append("</svg>")
    with open(path, "w") as fh:
        fh.write("\n".join(out) + "\n")


def curve_series(pairs, quantity):
    """One line per (point, code): demsweep solid, LIGGGHTS dashed; colour per point
    (per code when there is a single point)."""
    series = []
    single = len(pairs) == 1
    for i, (point, d, l) in enumerate(pairs):
        for run in (d, l):
            if run.curve is None:
                continue
            colour = CODE_COLOUR[run.code] if single else PALETTE[i % len(PALETTE)]
            label = CODE_LABEL[run.code] if single else f"{CODE_LABEL[run.code]} {point}"
            pts = [(h * 1e3, f) for h, f in zip(run.curve["depth_m"], run.curve[quantity])]
            series.append({"label": label, "colour": colour, "dashed": run.code == "liggghts", "points": pts})
    return series


def figures_for_case(case, pairs, fig_dir, link_dir):
    """Writes the F(h) overlays of a case; returns Markdown image lines."""
    lines = []
    for q, label in QUANTITIES:
        name = f"{case}_{q[:-2]}.svg"
        svg_plot(
            os.path.join(fig_dir, name),
            f"{label}(h) — {case}" + ("  (solid: demsweep, dashed: LIGGGHTS)" if len(pairs) > 1 else ""),
            "depth h of the bottom face below z_s (mm)",
            f"{label} on the intruder (N)",
            curve_series(pairs, q),
        )
        lines += [f"![{label}(h), {case}]({link_dir}/{name})", ""]
    return lines


def figure_k_mu(pairs, fig_dir, link_dir):
    series = []
    for code_i, code in enumerate(CODES):
        pts = [(mu_of(p), runs[code_i].k) for p, *runs in pairs if mu_of(p) is not None]
        series.append(
            {
                "label": CODE_LABEL[code],
                "colour": CODE_COLOUR[code],
                "dashed": code == "liggghts",
                "markers": True,
                "points": [(m, k if k is not None else float("nan")) for m, k in pts],
            }
        )
    name = "c_friction_k_mu.svg"
    svg_plot(os.path.join(fig_dir, name), "k against μ — c_friction", "friction μ (particle–particle)", "k (linear-stage slope)", series)
    return f"![k against μ]({link_dir}/{name})"


# --------------------------------------------------------------------------
# Case sections
# --------------------------------------------------------------------------


def pairs_of(case_data):
    return [(p, runs["demsweep"], runs["liggghts"]) for p, runs in case_data.items()]


def both_band_sets(d, l):
    """(equal depth d, equal depth l, equal position d, equal position l)."""
    return (
        point_bands(d),
        point_bands(l),
        point_bands(d, position_shift(d, l)) if position_shift(d, l) is not None else None,
        point_bands(l),
    )


def section_common(pairs, args):
    """Surface, fits and beds tables shared by all cases."""
    return [
        "### Free surfaces",
        "",
        "Equal-position bands measure the bottom-face height z_b = z_s − depth from the LIGGGHTS surface "
        "(depth′ = z_s,LIGGGHTS − z_b for both codes); a surface offset between the codes shows as the "
        "difference between the equal-depth and equal-position tables.",
        "",
        table_surfaces(pairs),
        "",
        "### Fits",
        "",
        table_fits(pairs, args),
        "",
        table_k_diff(pairs),
        "",
        "### Beds",
        "",
        table_beds(pairs),
        "",
    ]


def section_a(case, pairs, args, fig_dir, link_dir):
    point, d, l = pairs[0] if pairs else ("seed1", None, None)
    bd, bl, pd, pl = both_band_sets(d, l)
    lines = [
        "### Band means at equal depth h",
        "",
        table_band_comparison(bd, bl),
        "",
        "### Band means at equal intruder position (depth′ below the LIGGGHTS surface)",
        "",
        table_band_comparison(pd, pl) if pd is not None else "z_s of a code unknown: no equal-position comparison.",
        "",
    ]
    lines += section_common(pairs, args)
    lines += ["### Figures", ""] + figures_for_case(case, pairs, fig_dir, link_dir) + [""]
    verdict = band_criterion("(a)", bd, bl, d.k if d else None, l.k if l else None, TOL_A, "bands at equal h")
    info = band_criterion("(a, equal position, informative)", pd, pl, d.k if d else None, l.k if l else None, TOL_A, "bands at equal z_b")
    lines += [verdict.line(), "", f"_Informative, not the criterion:_ {info.verdict} — {info.details}", ""]
    return lines, [verdict]


def section_b(case, pairs, args, fig_dir, link_dir):
    lines = []
    per_d, per_l, pos_d, pos_l = [], [], [], []
    for point, d, l in pairs:
        bd, bl, pd, pl = both_band_sets(d, l)
        per_d.append(bd)
        per_l.append(bl)
        pos_d.append(pd)
        pos_l.append(pl if pd is not None else None)
    md_, ml_ = seed_mean_bands(per_d), seed_mean_bands(per_l)
    pd_, pl_ = seed_mean_bands(pos_d), seed_mean_bands(pos_l)
    summary, stats = table_seed_summary(pairs)
    lines += [
        "### Band means averaged over seeds, at equal depth h (mean ± s.d. over seeds)",
        "",
        table_band_comparison(md_, ml_, with_sd=True),
        "",
        "### Band means averaged over seeds, at equal intruder position (depth′ below each seed's LIGGGHTS surface)",
        "",
        table_band_comparison(pd_, pl_, with_sd=True),
        "",
        "### Per seed, at equal depth h",
        "",
    ]
    for (point, _, _), bd, bl in zip(pairs, per_d, per_l):
        lines += [f"**{point}**", "", table_band_comparison(bd, bl), ""]
    lines += ["### Seed statistics (mean ± s.d. over seeds)", "", summary, ""]
    lines += section_common(pairs, args)
    lines += ["### Figures", ""] + figures_for_case(case, pairs, fig_dir, link_dir) + [""]
    missing_seeds = [p for p, d, l in pairs if d.curve is None or l.curve is None]
    verdict = band_criterion(
        "(b)", md_, ml_, stats["demsweep"]["k"].mean, stats["liggghts"]["k"].mean, TOL_B, "seed-mean bands at equal h"
    )
    expected = len(CASES[case])
    if missing_seeds or stats["demsweep"]["k"].n < expected or stats["liggghts"]["k"].n < expected:
        verdict.details += (
            f"; seeds with both curves: {len(pairs) - len(missing_seeds)}/{len(pairs)}, fits: "
            f"demsweep {stats['demsweep']['k'].n}, LIGGGHTS {stats['liggghts']['k'].n} of {expected}"
        )
        if verdict.verdict == "PASS":
            verdict.verdict = "INCOMPLETE"
    info = band_criterion(
        "(b, equal position, informative)", pd_, pl_, stats["demsweep"]["k"].mean, stats["liggghts"]["k"].mean, TOL_B, "seed-mean bands at equal z_b"
    )
    lines += [verdict.line(), "", f"_Informative, not the criterion:_ {info.verdict} — {info.details}", ""]
    return lines, [verdict]


def section_c(case, pairs, args, fig_dir, link_dir):
    deep = {}  # (point, code) -> deep-band F_bottom mean
    lines = ["### k and deep-band F_bottom against μ", ""]
    rows = []
    for point, d, l in pairs:
        bd, bl = point_bands(d), point_bands(l)
        fd = bd["f_bottom_n"][DEEP_BAND].mean if bd else None
        fl = bl["f_bottom_n"][DEEP_BAND].mean if bl else None
        deep[(point, "demsweep")], deep[(point, "liggghts")] = fd, fl
        rows.append([fmt(mu_of(point), ".2f"), fmt(d.k), fmt(l.k), fmt_pct(rel_diff(d.k, l.k)), fmt(fd), fmt(fl), fmt_pct(rel_diff(fd, fl))])
    lines += [
        md_table(["μ", "k demsweep", "k LIGGGHTS", "Δk", f"F_bottom {band_label(BANDS_MM[DEEP_BAND])} d (N)", "l (N)", "Δ"], rows),
        "",
    ]
    by_mu = {mu_of(p): (p, d, l) for p, d, l in pairs if mu_of(p) is not None}
    ref = by_mu.get(MU_REF)
    change_rows, checks, parts = [], [], []
    for target in (0.2, 0.8):
        tgt = by_mu.get(target)
        for what in ("k", "F_bottom deep"):
            changes = {}
            for ci, code in enumerate(CODES):
                if ref is None or tgt is None:
                    changes[code] = None
                    continue
                if what == "k":
                    a, b = ref[1 + ci].k, tgt[1 + ci].k
                else:
                    a, b = deep.get((ref[0], code)), deep.get((tgt[0], code))
                changes[code] = rel_diff(b, a)
            same, ratio, ok = trend_check(changes["demsweep"], changes["liggghts"])
            checks.append(ok)
            label = f"{what}: μ {MU_REF} → {target}"
            change_rows.append(
                [
                    label,
                    fmt_pct(changes["demsweep"]),
                    fmt_pct(changes["liggghts"]),
                    {True: "yes", False: "no"}.get(same, DASH),
                    fmt(ratio, ".2f"),
                    {True: "trend", False: "NO trend"}.get(ok, DASH),
                ]
            )
            parts.append(
                f"{label}: d {fmt_pct(changes['demsweep'])} vs l {fmt_pct(changes['liggghts'])}"
                f" (ratio {fmt(ratio, '.2f')})"
            )
    lines += [
        "### Change from μ 0.5 (trend = same sign and sizes within a factor 2)",
        "",
        md_table(["change", "demsweep", "LIGGGHTS", "same sign", "size ratio d/l", "verdict"], change_rows),
        "",
    ]
    lines += ["### Per μ, band means at equal depth h", ""]
    for point, d, l in pairs:
        lines += [f"**{point}**", "", table_band_comparison(point_bands(d), point_bands(l)), ""]
    lines += ["### Per μ, band means at equal intruder position (depth′ below the LIGGGHTS surface)", ""]
    for point, d, l in pairs:
        sh = position_shift(d, l)
        text = table_band_comparison(point_bands(d, sh), point_bands(l)) if sh is not None else "z_s of a code unknown."
        lines += [f"**{point}**", "", text, ""]
    lines += section_common(pairs, args)
    lines += ["### Figures", "", figure_k_mu(pairs, fig_dir, link_dir), ""]
    lines += figures_for_case(case, pairs, fig_dir, link_dir) + [""]
    verdict = Verdict("(c)", combine(checks), "; ".join(parts) + f" (same sign, sizes within ×{TREND_FACTOR:g})")
    lines += [verdict.line(), ""]
    return lines, [verdict]


SECTIONS = {"a_same_packing": section_a, "b_poured": section_b, "c_friction": section_c}


# --------------------------------------------------------------------------
# Inventory and top-level assembly
# --------------------------------------------------------------------------


def inventory(data):
    """Table of what is on disk, and a list of what is missing or broken."""
    rows, missing = [], []
    for case, points in data.items():
        for point, runs in points.items():
            for code in CODES:
                r = runs[code]
                where = f"{case}/{point}/{code}"
                if not r.exists:
                    rows.append([case, point, CODE_LABEL[code], "folder missing", DASH, DASH])
                    missing.append(f"`{where}/` — folder missing")
                    continue
                curve = f"{len(r.curve['depth_m'])} rows" if r.curve else "missing/bad"
                fit = DASH if r.fit is None else ("error" if r.fit_error is not None else "ok")
                meta = "ok" if r.meta else "missing/bad"
                rows.append([case, point, CODE_LABEL[code], curve, fit, meta])
                for p in r.problems:
                    missing.append(f"`{where}/` — {p}")
                if r.fit_error is not None:
                    missing.append(f"`{where}/` — fit error: {r.fit_error}")
    return md_table(["case", "point", "code", "curve.csv", "fit.json", "meta.json"], rows), missing


def build_report(args):
    data = load_results(args.results)
    os.makedirs(args.figures, exist_ok=True)
    out_dir = os.path.dirname(os.path.abspath(args.out))
    link_dir = os.path.relpath(os.path.abspath(args.figures), out_dir).replace(os.sep, "/")

    inv_table, missing = inventory(data)
    body, verdicts = [], []
    for case, points in data.items():
        pairs = pairs_of(points)
        lines, v = SECTIONS[case](case, pairs, args, args.figures, link_dir)
        body += [f"## {CASE_TITLE[case]}", ""] + lines
        verdicts += v

    head = [
        "# Validation: demsweep against LIGGGHTS 3.8",
        "",
        "<!-- intro: validation/intro.md -->",
        read_text(os.path.join(os.path.dirname(os.path.abspath(__file__)), "intro.md")),
        "",
        f"Intruder: equivalent radius R = {args.radius * 1e3:g} mm, height L = {args.height * 1e3:g} mm; "
        f"grain density {args.density:g} kg/m³, mean grain diameter d = {args.dmean * 1e3:g} mm. "
        "Forces act on the intruder, z up (resisting). Δ = (demsweep − LIGGGHTS) / LIGGGHTS. "
        f"Depth bands: {', '.join(band_label(b) for b in BANDS_MM)}. Missing values: {DASH}.",
        "",
        "## Criteria",
        "",
        md_table(["criterion", "verdict", "numbers"], [[v.name, v.verdict, v.details] for v in verdicts]),
        "",
        "(a) every band of F_total,z and F_bottom and k within 5 %; (b) seed-mean bands and mean k within 10 %; "
        "(c) for k and deep-band F_bottom, the change from μ 0.5 to 0.2 and to 0.8 has the same sign in both "
        "codes and sizes within a factor 2. INCOMPLETE = some number could not be evaluated and none failed.",
        "",
        "<!-- discussion: validation/discussion.md -->",
        read_text(os.path.join(os.path.dirname(os.path.abspath(__file__)), "discussion.md")),
        "",
        "## Inventory",
        "",
        inv_table,
        "",
    ]
    if missing:
        head += ["Missing or broken:", ""] + [f"- {m}" for m in missing] + [""]
    else:
        head += ["All expected folders and files are present.", ""]
    cmd = "python3 " + shlex.join(sys.argv)
    tail = ["---", "", "Regenerate this report with:", "", "```", cmd, "```", ""]
    text = "\n".join(head + body + tail)
    os.makedirs(out_dir, exist_ok=True)
    with open(args.out, "w") as fh:
        fh.write(text)
    return verdicts, missing


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("results", help="validation/results directory")
    p.add_argument("--out", default="docs/validation.md", help="Markdown file to write")
    p.add_argument("--figures", default="docs/validation/", help="directory for the SVG figures")
    p.add_argument("--radius", type=float, default=0.010, help="intruder equivalent radius R (m)")
    p.add_argument("--height", type=float, default=0.025, help="intruder height L (m)")
    p.add_argument("--density", type=float, default=1500.0, help="grain density (kg/m3)")
    p.add_argument("--dmean", type=float, default=0.00325, help="mean grain diameter (m)")
    return p.parse_args(argv)


def main(argv=None):
    args = parse_args(argv)
    if not os.path.isdir(args.results):
        print(f"warning: {args.results} is not a directory; every run will show as missing", file=sys.stderr)
    verdicts, missing = build_report(args)
    for v in verdicts:
        print(f"criterion {v.name}: {v.verdict} — {v.details}")
    print(f"{len(missing)} missing/broken item(s)" + (":" if missing else ""))
    for m in missing:
        print("  " + m.replace("`", ""))
    print(f"wrote {args.out} and figures in {args.figures}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
