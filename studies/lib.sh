# The parts every study shares (sourced by studies/*.sh): a server on an SQLite file in the
# study's folder, its finished results in and out of results.sql, sweeps submitted once from
# job files with their grid narrowed, and workers at nice 10 (one thread each unless THREADS
# says otherwise).
#
# The database is not in the repository, its finished results are: results.sql (the results
# and curves tables as SQL text) is loaded into a new database before anything is submitted,
# so that on a fresh clone every finished run is answered from the result cache (same spec
# hash and solver version) and only the rest is simulated. `work` snapshots after every
# finished run.
#
# A study's results are those of one solver version, and the cache answers a run only for
# the same version: a study whose results a later solver would compute otherwise (a bump of
# the version of its beds) names the commit of its solver in $DIR/solver.commit, and its
# binary is built from that commit (a git worktree in target/studies/COMMIT, built once into
# target/studies/build-COMMIT, about 4 minutes cold).
#
# The caller sets DIR (the study's folder) and PORT, and may set DS=/path/to/demsweep
# (default: the study's pinned solver, else target/release/demsweep, built unless NO_BUILD
# is set). Each run's bed is cached in $DEMSWEEP_BED_CACHE (default $DIR/beds).
set -euo pipefail
if [ -z "${DS:-}" ] && [ -f "$DIR/solver.commit" ]; then
  commit=$(cat "$DIR/solver.commit")
  tree=target/studies/$commit
  [ -d "$tree" ] || git worktree add --detach "$tree" "$commit" > /dev/null
  DS=target/studies/build-$commit/release/demsweep
  [ -n "${NO_BUILD:-}" ] || cargo build --release -q --manifest-path "$tree/Cargo.toml" \
    --target-dir "target/studies/build-$commit"
fi
DS=${DS:-target/release/demsweep}
[ -n "${NO_BUILD:-}" ] || [ "$DS" != target/release/demsweep ] || cargo build --release -q
mkdir -p "$DIR"
export DEMSWEEP_BED_CACHE=${DEMSWEEP_BED_CACHE:-$PWD/$DIR/beds}
DB=$DIR/study.db
RESULTS=$DIR/results.sql
export DEMSWEEP_SERVER=http://127.0.0.1:$PORT

start_server() {
  [ -f "$DIR/submit.token" ] || "$DS" token create --db "$DB" --role submit > "$DIR/submit.token"
  [ -f "$DIR/work.token" ] || "$DS" token create --db "$DB" --role work > "$DIR/work.token"
  "$DS" serve --db "$DB" --listen 127.0.0.1:$PORT >> "$DIR/server.log" 2>&1 &
  SERVER=$!
  trap 'kill $(jobs -p) 2>/dev/null; wait' EXIT
  for _ in $(seq 100); do
    curl -sf "$DEMSWEEP_SERVER/healthz" > /dev/null && { import_results; return; }
    sleep 0.1
  done
  echo "server did not start (see $DIR/server.log)" >&2; exit 1
}

# a server of its own on a fresh database loaded from results.sql, with no worker: what a
# report submits is answered from the result cache and the rest stays queued, without
# touching a running study (whose workers would lease the report's open runs)
start_report_server() {
  DB=$(mktemp -d)/report.db
  PORT=$((PORT + 1)); export DEMSWEEP_SERVER=http://127.0.0.1:$PORT
  rm -f "$DIR/submit.token.report"
  "$DS" token create --db "$DB" --role submit > "$DIR/submit.token.report"
  "$DS" serve --db "$DB" --listen 127.0.0.1:$PORT >> "$DIR/server-report.log" 2>&1 &
  SERVER=$!
  trap 'kill $(jobs -p) 2>/dev/null; wait' EXIT
  for _ in $(seq 100); do curl -sf "$DEMSWEEP_SERVER/healthz" > /dev/null && break; sleep 0.1; done
  import_results
  export DEMSWEEP_TOKEN=$(cat "$DIR/submit.token.report")
}

# the finished results in and out of the database (python's sqlite3: no sqlite3 binary needed)
import_results() {
  [ -s "$RESULTS" ] || return 0
  python3 - "$DB" "$RESULTS" <<'PY'
import sqlite3, sys
con = sqlite3.connect(sys.argv[1], timeout=30)
before = con.execute("SELECT count(*) FROM results").fetchone()[0]
con.executescript(open(sys.argv[2]).read())
after = con.execute("SELECT count(*) FROM results").fetchone()[0]
print(f"results.sql: {after - before} results loaded ({after} in the database)")
PY
}
snapshot() {
  python3 - "$DB" "$RESULTS" <<'PY'
import sqlite3, sys
con = sqlite3.connect(sys.argv[1], timeout=30)
lines = ["BEGIN;"]
for table in ("results", "curves"):
    cols = [r[1] for r in con.execute(f"PRAGMA table_info({table})")]
    for row in con.execute(f"SELECT {', '.join(cols)} FROM {table} ORDER BY 1"):
        vals = ", ".join("NULL" if v is None else str(v) if isinstance(v, (int, float))
                         else "'" + str(v).replace("'", "''") + "'" for v in row)
        lines.append(f"INSERT OR IGNORE INTO {table} ({', '.join(cols)}) VALUES ({vals});")
lines.append("COMMIT;")
open(sys.argv[2], "w").write("\n".join(lines) + "\n")
# the run specs of the results, for readers of results.sql without a database
import json, os
# run_specs since migration 0005 (one row per spec), runs.spec_json before it
table = "run_specs" if con.execute(
    "SELECT 1 FROM sqlite_master WHERE name = 'run_specs'").fetchone() else "runs"
specs = {h: json.loads(t) for h, t in con.execute(
    f"SELECT DISTINCT r.spec_hash, r.spec_json FROM {table} r JOIN results s ON s.spec_hash = r.spec_hash")}
# the specs of results that were loaded from results.sql but not submitted to this database
# (another job of the study) are kept from the file's last version
path = os.path.join(os.path.dirname(sys.argv[2]), "specs.json")
hashes = {h for (h,) in con.execute("SELECT spec_hash FROM results")}
if os.path.exists(path):
    specs = {**{h: s for h, s in json.load(open(path)).items() if h in hashes}, **specs}
json.dump(specs, open(path, "w"), indent=1, sort_keys=True)
n = con.execute("SELECT count(*) FROM results").fetchone()[0]
print(f"{sys.argv[2]}: {n} results")
PY
}

# narrow JOB NAME SEEDS [WIDTHS]: the job file on stdout with its name replaced and its seeds
# (and box sides) narrowed where given
narrow() {
  python3 - "$@" <<'PY'
import re, sys
job, name, seeds, widths = (sys.argv[1:] + [""])[:4]
s = open(job).read()
s = re.sub(r'^name = ".*"', f'name = "{name}"', s, flags=re.M)
if seeds:
    s = re.sub(r'^"bed.seed" = \[.*\]', f'"bed.seed" = [{seeds}]', s, flags=re.M)
if widths:
    s = re.sub(r'^"bed.width\+bed.length" = \[.*\]', f'"bed.width+bed.length" = [{widths}]', s, flags=re.M)
print(s)
PY
}

# submit JOB NAME SEEDS [WIDTHS]: the job file with its seeds (and box sides) narrowed, once;
# the sweep id is kept in $DIR/NAME.id
submit() {
  local job=$1 name=$2 seeds=$3 widths=${4:-}
  [ -f "$DIR/$name.id" ] && return
  narrow "$job" "$name" "$seeds" "$widths" > "$DIR/$name.toml"
  DEMSWEEP_TOKEN=$(cat "$DIR/submit.token") "$DS" submit "$DIR/$name.toml" | tail -1 > "$DIR/$name.id"
  echo "submitted $name as sweep $(cat "$DIR/$name.id")"
}

# work NAME: WORKERS (default 2) workers of THREADS threads (default 1) at nice 10 until the
# server stops (a curve is the same at any thread count, so a study's last run may take both
# cores: WORKERS=1 THREADS=2); the finished results are snapshotted whenever their number grows
work() {
  for w in $(seq "${WORKERS:-2}"); do
    nice -n 10 "$DS" worker --token "$(cat "$DIR/work.token")" --threads "${THREADS:-1}" --name "$1-$w" >> "$DIR/worker-$w.log" 2>&1 &
    # with autogroup scheduling, nice counts only inside a session: lower the session's too,
    # so that a build or a benchmark beside the study takes the cores first
    echo 10 > "/proc/$!/autogroup" 2>/dev/null || true
  done
  local seen=-1
  while kill -0 $SERVER 2>/dev/null; do
    n=$(python3 -c "import sqlite3,sys; print(sqlite3.connect(sys.argv[1], timeout=30).execute('SELECT count(*) FROM results').fetchone()[0])" "$DB")
    if [ "$n" != "$seen" ]; then snapshot; seen=$n; fi
    sleep 60
  done
}
