#!/usr/bin/env python3
"""Post-processing of demsweep's LIGGGHTS decks (plain python3, no numpy).

  surface settled.dump --radius R --column C
      free surface z_s (m) by demsweep's rule: square columns of side C aligned at the axis
      (index floor(x/C), floor(y/C)); the columns whose centre lies in the disc of radius 2R
      around the axis count, each with the highest grain top z + r of ALL its grains (also
      those past the disc's edge); z_s = mean of these maxima.
  phi settled.dump --width W --length L --dmax D --zs ZS
      interior solid fraction: grain volume inside the box one D in from the side walls and
      the floor and one D below ZS, divided by its volume. Computed exactly from the geometry
      (sphere-box intersection, slice areas in closed form, integrated over z by Gauss-Legendre
      quadrature, relative error < 1e-6); overlaps of touching grains (~1e-6 of the volume)
      are counted twice.
  curve forces.csv --zs ZS [--contacts lateral_contacts.dump --nout N] > curve.csv
      demsweep's curve columns
      depth_m,f_bottom_n,f_lat_normal_n,f_lat_tangential_n,f_lateral_z_n,f_total_z_n,f_rim_z_n
      (forces on the intruder in N, z up; depth = ZS - window mean of the bottom z).
      f_rim_z_n: vertical force of the lateral mesh's copies of the rim contacts (LIGGGHTS
      gives a grain on the rim a contact with the bottom mesh AND one with the lateral mesh,
      each with the whole force; see lateral_windows).
      f_lat_normal / f_lat_tangential come from the per-contact dump (sum over the lateral
      mesh's contacts of |F_n| and |F_t| about LIGGGHTS' contact normal, averaged over the
      same window as the mesh totals); without it they are written as nan.
  data settled.dump --box XLO XHI YLO YHI ZLO ZHI [--density RHO] > packing.data
      a read_data file (atom_style granular, 3 atom types) of the dump's grains.
"""
import math
import sys


def fail(msg):
    sys.stderr.write("demsweep_liggghts.py: %s\n" % msg)
    sys.exit(2)


def read_dump(path):
    """Last snapshot of a LIGGGHTS dump custom with columns x y z radius (any order)."""
    lines = open(path).read().split("\n")
    starts = [k for k, l in enumerate(lines) if l.startswith("ITEM: ATOMS")]
    if not starts:
        fail("%s: no 'ITEM: ATOMS' line" % path)
    k = starts[-1]
    cols = lines[k].split()[2:]
    try:
        ix, iy, iz, ir = (cols.index(c) for c in ("x", "y", "z", "radius"))
    except ValueError:
        fail("%s: the ATOMS line needs x y z radius" % path)
    grains = []
    for l in lines[k + 1:]:
        if l.startswith("ITEM:"):
            break
        v = l.split()
        if v:
            grains.append((float(v[ix]), float(v[iy]), float(v[iz]), float(v[ir])))
    return grains


def surface(grains, radius, column):
    tops = {}
    disc2 = (2.0 * radius) ** 2
    for x, y, z, r in grains:
        key = (math.floor(x / column), math.floor(y / column))
        mx, my = (key[0] + 0.5) * column, (key[1] + 0.5) * column
        if mx * mx + my * my > disc2:
            continue
        t = z + r
        if t > tops.get(key, -1e300):
            tops[key] = t
    if not tops:
        fail("no grain column inside the disc")
    return sum(tops.values()) / len(tops)


# ---- exact solid fraction -------------------------------------------------------------

def _prim(x, rho):
    """Integral of sqrt(rho^2 - t^2) dt from -rho to x (x clipped to [-rho, rho])."""
    x = max(-rho, min(rho, x))
    return 0.5 * (x * math.sqrt(max(rho * rho - x * x, 0.0)) + rho * rho * math.asin(x / rho)) \
        + 0.25 * math.pi * rho * rho


def _quadrant(a, b, rho):
    """Area of {X <= a, Y <= b} inside the disc of radius rho centred at the origin."""
    if rho <= 0.0:
        return 0.0
    if a <= -rho or b <= -rho:
        return 0.0
    a = min(a, rho)
    # integrate over X in [-rho, a] the length of Y in [-s, min(b, s)], s = sqrt(rho^2-X^2)
    # where s <= b the full chord 2s counts; where s > b, the part b + s
    if b >= rho:
        return 2.0 * _prim(a, rho)
    # s(X) > b  <=>  |X| < c, c = sqrt(rho^2 - b^2) (b may be negative: then s > b always
    # where the chord exists, but the length b + s only counts where b + s > 0, |X| < c too)
    c = math.sqrt(rho * rho - b * b)
    if b >= 0.0:
        # X in [-rho, -c]: 2s ; X in [-c, c]: b + s ; X in [c, rho]: 2s
        total = 0.0
        x0, x1 = -rho, min(a, -c)
        if x1 > x0:
            total += 2.0 * (_prim(x1, rho) - _prim(x0, rho))
        x0, x1 = -c, min(a, c)
        if x1 > x0:
            total += b * (x1 - x0) + (_prim(x1, rho) - _prim(x0, rho))
        x0, x1 = c, a
        if x1 > x0:
            total += 2.0 * (_prim(x1, rho) - _prim(x0, rho))
        return total
    # b < 0: only |X| < c has b + s > 0
    x0, x1 = -c, min(a, c)
    if x1 <= x0:
        return 0.0
    return b * (x1 - x0) + (_prim(x1, rho) - _prim(x0, rho))


def _disc_rect(cx, cy, rho, x0, x1, y0, y1):
    """Area of the disc (cx, cy, rho) inside the rectangle [x0,x1] x [y0,y1]."""
    q = lambda a, b: _quadrant(a - cx, b - cy, rho)
    return q(x1, y1) - q(x0, y1) - q(x1, y0) + q(x0, y0)


_GL_X = [-0.9894009349916499, -0.9445750230732326, -0.8656312023878318, -0.7554044083550030,
         -0.6178762444026438, -0.4580167776572274, -0.2816035507792589, -0.0950125098376374,
         0.0950125098376374, 0.2816035507792589, 0.4580167776572274, 0.6178762444026438,
         0.7554044083550030, 0.8656312023878318, 0.9445750230732326, 0.9894009349916499]
_GL_W = [0.0271524594117541, 0.0622535239386479, 0.0951585116824928, 0.1246289712555339,
         0.1495959888165767, 0.1691565193950025, 0.1826034150449236, 0.1894506104550685,
         0.1894506104550685, 0.1826034150449236, 0.1691565193950025, 0.1495959888165767,
         0.1246289712555339, 0.0951585116824928, 0.0622535239386479, 0.0271524594117541]


def _sphere_box(x, y, z, r, lo, hi):
    if (x - r >= lo[0] and x + r <= hi[0] and y - r >= lo[1] and y + r <= hi[1]
            and z - r >= lo[2] and z + r <= hi[2]):
        return 4.0 / 3.0 * math.pi * r ** 3
    if (x + r <= lo[0] or x - r >= hi[0] or y + r <= lo[1] or y - r >= hi[1]
            or z + r <= lo[2] or z - r >= hi[2]):
        return 0.0
    # z = z0 + r sin(t): dz = r cos t dt, slice radius r cos t (smooth at the poles);
    # the t range is cut where the box's z faces are, and in 8 panels of 16 points each
    t0 = math.asin(max(-1.0, min(1.0, (lo[2] - z) / r)))
    t1 = math.asin(max(-1.0, min(1.0, (hi[2] - z) / r)))
    vol = 0.0
    panels = 8
    h = (t1 - t0) / panels
    for p in range(panels):
        a = t0 + p * h
        for xi, wi in zip(_GL_X, _GL_W):
            t = a + 0.5 * h * (xi + 1.0)
            rho = r * math.cos(t)
            vol += 0.5 * h * wi * r * math.cos(t) * _disc_rect(x, y, rho, lo[0], hi[0], lo[1], hi[1])
    return vol


def phi(grains, width, length, dmax, zs):
    lo = (-0.5 * width + dmax, -0.5 * length + dmax, dmax)
    hi = (0.5 * width - dmax, 0.5 * length - dmax, zs - dmax)
    if hi[2] <= lo[2] or hi[0] <= lo[0] or hi[1] <= lo[1]:
        fail("the interior box is empty")
    v = sum(_sphere_box(x, y, z, r, lo, hi) for x, y, z, r in grains)
    return v / ((hi[0] - lo[0]) * (hi[1] - lo[1]) * (hi[2] - lo[2]))


# ---- curve ----------------------------------------------------------------------------

def read_forces(path):
    rows = []
    header = None
    for l in open(path):
        l = l.strip()
        if not l or l.startswith("#"):
            continue
        if header is None:
            header = l.split(",")
            continue
        v = l.split(",")
        rows.append(dict(zip(header, (float(x) for x in v))))
    if header is None:
        fail("%s is empty" % path)
    return rows


def lateral_windows(path, nout, mesh=1, bottom=0):
    """{window end step: (mean sum |F_n|, mean sum |F_t|, mean rim F_z)} over the lateral
    mesh's contacts, snapshot steps s in (end - nout, end] (the steps fix ave/time samples).

    Rim: LIGGGHTS gives a grain on the bottom rim one contact with each mesh (bottom and
    lateral), each with the whole force. The rim force reported is the vertical force on the
    intruder of the lateral copies of those doubled contacts (grains touching both meshes in
    a snapshot): what LIGGGHTS counts twice, and what demsweep's f_rim_z_n counts once."""
    sums = {}
    with open(path) as f:
        while True:
            l = f.readline()
            if not l:
                break
            if not l.startswith("ITEM: TIMESTEP"):
                continue
            step = int(f.readline())
            f.readline()  # ITEM: NUMBER OF ENTRIES
            n = int(f.readline())
            for _ in range(4):  # ITEM: BOX BOUNDS + 3 lines
                f.readline()
            head = f.readline().split()[2:]
            im = head.index("c_cwl[1]")
            ia = head.index("c_cwl[3]")
            fn = [head.index("c_cwl[%d]" % k) for k in (4, 5, 6)]
            ft = [head.index("c_cwl[%d]" % k) for k in (7, 8, 9)]
            sn = st = 0.0
            on_bottom = set()
            lateral_z = {}
            for _ in range(n):
                v = f.readline().split()
                m = int(float(v[im]))
                atom = int(float(v[ia]))
                if m == bottom:
                    on_bottom.add(atom)
                if m != mesh:
                    continue
                sn += math.sqrt(sum(float(v[i]) ** 2 for i in fn))
                st += math.sqrt(sum(float(v[i]) ** 2 for i in ft))
                # the dump gives the force on the grain; the intruder gets the opposite
                lateral_z[atom] = lateral_z.get(atom, 0.0) - float(v[fn[2]]) - float(v[ft[2]])
            rim = sum(z for a, z in lateral_z.items() if a in on_bottom)
            end = -(-step // nout) * nout
            acc = sums.setdefault(end, [0, 0.0, 0.0, 0.0])
            acc[0] += 1
            acc[1] += sn
            acc[2] += st
            acc[3] += rim
    return {e: (a[1] / a[0], a[2] / a[0], a[3] / a[0]) for e, a in sums.items()}


def curve(forces, zs, contacts=None, nout=None):
    rows = read_forces(forces)
    lat = lateral_windows(contacts, nout) if contacts else {}
    out = ["depth_m,f_bottom_n,f_lat_normal_n,f_lat_tangential_n,f_lateral_z_n,f_total_z_n,f_rim_z_n"]
    nan = float("nan")
    for r in rows:
        if r["zbot_mean_m"] == 0.0:
            continue  # fix print ran before fix ave/time's first full window
        step = int(r["step"])
        fb, fl, ft = r["fbot_z"], r["flat_z"], r["ftop_z"]
        ln, lt, rim = lat.get(step, (nan, nan, nan))
        vals = [zs - r["zbot_mean_m"], fb, ln, lt, fl, fb + fl + ft, rim]
        out.append(",".join(repr(v) if v == v else "nan" for v in vals))
    return "\n".join(out) + "\n"


def data_file(grains, box, density):
    out = ["LIGGGHTS data file of %d grains (atom_style granular), SI units" % len(grains), "",
           "%d atoms" % len(grains), "3 atom types", "",
           "%r %r xlo xhi" % (box[0], box[1]), "%r %r ylo yhi" % (box[2], box[3]),
           "%r %r zlo zhi" % (box[4], box[5]), "", "Atoms", ""]
    for k, (x, y, z, r) in enumerate(grains):
        out.append("%d 1 %r %r %r %r %r" % (k + 1, 2.0 * r, density, x, y, z))
    return "\n".join(out) + "\n"


def main(argv):
    if len(argv) < 2 or argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0 if argv and argv[0] in ("-h", "--help") else 2
    cmd, path, rest = argv[0], argv[1], argv[2:]
    opts = {}
    k = 0
    while k < len(rest):
        if not rest[k].startswith("--"):
            fail("unexpected argument %r" % rest[k])
        name = rest[k][2:]
        if name == "box":
            opts[name] = [float(v) for v in rest[k + 1:k + 7]]
            k += 7
        else:
            opts[name] = rest[k + 1]
            k += 2

    def need(name, conv=float):
        if name not in opts:
            fail("%s needs --%s" % (cmd, name))
        return conv(opts[name])

    if cmd == "surface":
        print(repr(surface(read_dump(path), need("radius"), need("column"))))
    elif cmd == "phi":
        print(repr(phi(read_dump(path), need("width"), need("length"), need("dmax"), need("zs"))))
    elif cmd == "curve":
        contacts = opts.get("contacts")
        nout = need("nout", int) if contacts else None
        sys.stdout.write(curve(path, need("zs"), contacts, nout))
    elif cmd == "data":
        sys.stdout.write(data_file(read_dump(path), need("box", list), float(opts.get("density", 1500))))
    else:
        fail("unknown subcommand %r" % cmd)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
