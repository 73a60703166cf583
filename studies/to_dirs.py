#!/usr/bin/env python3
"""A study's finished runs as run folders, for `demsweep table` over folders.

    python3 studies/to_dirs.py studies/NAME OUT

writes OUT/<result id>/{spec.json, curve.csv, run.json} from studies/NAME/results.sql and
specs.json. `demsweep table k-mu|field OUT/*/` then fits every curve with today's estimators
(a folder without a current fit.json is refitted), whatever solver version the study ran.
"""
import json
import os
import sqlite3
import sys

study, out = sys.argv[1], sys.argv[2]
con = sqlite3.connect(":memory:")
con.executescript(
    "CREATE TABLE results (id INTEGER PRIMARY KEY, spec_hash TEXT, solver_version TEXT, "
    "metrics_json TEXT, fit_json TEXT, created_at INTEGER);"
    "CREATE TABLE curves (result_id INTEGER PRIMARY KEY, csv TEXT);"
)
con.executescript(open(os.path.join(study, "results.sql")).read())
specs = json.load(open(os.path.join(study, "specs.json")))
n = 0
for rid, spec_hash, metrics, csv in con.execute(
    "SELECT r.id, r.spec_hash, r.metrics_json, c.csv FROM results r JOIN curves c ON c.result_id = r.id"
):
    if spec_hash not in specs:
        print(f"result {rid}: no spec for {spec_hash}", file=sys.stderr)
        continue
    d = os.path.join(out, str(rid))
    os.makedirs(d, exist_ok=True)
    json.dump(specs[spec_hash], open(os.path.join(d, "spec.json"), "w"), indent=1)
    open(os.path.join(d, "curve.csv"), "w").write(csv)
    open(os.path.join(d, "run.json"), "w").write(metrics)
    n += 1
print(f"{out}: {n} run folders")
