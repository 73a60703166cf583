#!/usr/bin/env python3
"""Rewrites the cost sentence of every sweep file's header in jobs/ from
`demsweep submit FILE --dry-run` (grains, steps, beds to settle, hours at the measured rate),
so that no header quotes a rate or a total by hand. tests/jobs.rs checks each header's figures
against the same plan.

usage: jobs/costs.py [path/to/demsweep]   (default target/release/demsweep)
"""
import pathlib
import re
import subprocess
import sys
import textwrap
import datetime

MARK = "Cost (`demsweep submit"


def human_hours(h):
    if h * 60 < 1:
        return "under a minute"
    if h < 1:
        return f"{h * 60:.0f} minutes"
    if h < 48:
        return f"{h:.1f} hours"
    return f"{h:,.0f} hours ({h / 24:,.0f} days)"


def main():
    root = pathlib.Path(__file__).resolve().parent.parent
    ds = sys.argv[1] if len(sys.argv) > 1 else str(root / "target/release/demsweep")
    for f in sorted((root / "jobs").glob("*.toml")):
        text = f.read_text()
        if "\n[grid]" not in text:
            continue
        out = subprocess.run(
            [ds, "submit", str(f), "--dry-run"], capture_output=True, text=True, check=True
        ).stdout.strip().splitlines()
        # the table of first runs, the total line, then for [replicates] / [refine] their
        # worst cases
        at = next(i for i, l in enumerate(out) if re.match(r"\d+ runs, \d+ beds", l))
        total, extra = out[at], out[at + 1:]
        out = out[: at + 1]
        m = re.match(
            r"(\d+) runs, (\d+) beds: (\S+) particle-steps \((\S+) penetrating, (\S+) settling\), "
            r"about (\S+) hours on (\d+) cores at (\S+) particle-steps/s per core",
            total,
        )
        if not m:
            sys.exit(f"{f.name}: unexpected plan line: {total}")
        runs, beds, ps, pen, settle, hours, cores, rate = m.groups()
        grains = [float(l.split("\t")[1]) for l in out[1:-1]]
        sentence_new = (
            f"{MARK} jobs/{f.name} --dry-run`, {datetime.date.today()}): {runs} runs on {beds} beds, about "
            f"{float(ps):.2g} particle-steps ({float(pen):.2g} penetrating, {float(settle):.2g} "
            f"settling the beds once), {'' if float(hours) * 60 < 1 else 'about '}{human_hours(float(hours))} on {cores} cores"
            f"{'' if float(hours) < 1 else f' ({float(hours) * int(cores):,.0f} core-hours)'} at "
            f"{float(rate) / 1e6:.1f} M particle-steps/s per core (a whole penetration: "
            f"`demsweep bench --threads 1` gave 7.2 M on an idle machine); "
            f"{min(grains):,.0f}-{max(grains):,.0f} grains a run, about "
            f"{max(grains) * 1500 / 1e9:.2g} GB of worker memory at most."
        )
        for line in extra:
            w = re.match(r"(replicates|refine) \((.*?)\): .*at worst (\d+) runs.*?(\S+) particle-steps.*about (\S+) hours on (\d+) cores", line)
            if not w:
                sys.exit(f"{f.name}: unexpected plan line: {line}")
            what, rule, n, ps_w, h_w, c_w = w.groups()
            sentence_new += (
                f" With [{what}] ({rule}): at worst {n} runs, about {float(ps_w):.2g} particle-steps, "
                f"about {human_hours(float(h_w))} on {c_w} cores."
            )
        lines = text.split("\n")
        n_head = next(i for i, l in enumerate(lines) if not l.startswith("#"))
        head = [l[2:] if l.startswith("# ") else l[1:] for l in lines[:n_head]]
        body = " ".join(h.strip() for h in head)
        # sentences end at a full stop followed by a space (decimals have none)
        kept = []
        for sentence in re.split(r"(?<=\.)\s+", body):
            if sentence.startswith((MARK, "With [replicates]", "With [refine]", "Estimate:", "Memory ~")):
                continue  # this script's last sentences, the old hand-written recipe
            if re.search(r"particle-steps|hours on|minutes on|minutes for", sentence):
                # "N runs (...): about X particle-steps, about Y hours ..." keeps "N runs (...)."
                sentence = re.sub(r":\s*(?:grains|about|~)\b.*$", ".", sentence)
            if sentence:
                kept.append(sentence)
        body = " ".join(kept) + " " + sentence_new
        wrapped = textwrap.wrap(body, width=90, break_on_hyphens=False)
        lines[:n_head] = ["# " + w for w in wrapped]
        f.write_text("\n".join(lines))
        print(f"{f.name}: {runs} runs, {float(ps):.2g} particle-steps, {human_hours(float(hours))}")


if __name__ == "__main__":
    main()
