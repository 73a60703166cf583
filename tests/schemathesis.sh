#!/usr/bin/env bash
# Property-based tests of the REST API against its generated OpenAPI document (schemathesis,
# from PyPI): every operation, the lease routes included, with random valid and invalid
# inputs; it fails on any 5xx, any answer whose status code, content type or body is not the
# documented one, and any crash. Run it after `cargo build --release`:
#
#   tests/schemathesis.sh [examples per operation = 120]
#
# The server runs on a fresh SQLite file and a free loopback port with an admin token (both
# roles) and one real sweep, so that ids 1 and the sweep's runs exist. schemathesis is
# installed into a virtualenv in $SCHEMATHESIS_VENV (default target/schemathesis-venv).
# Output: the schemathesis report, and the counts on the last line.
set -euo pipefail
cd "$(dirname "$0")/.."
DS=${DS:-target/release/demsweep}
examples=${1:-120}
venv=${SCHEMATHESIS_VENV:-target/schemathesis-venv}
if [ ! -x "$venv/bin/schemathesis" ]; then
  python3 -m venv "$venv"
  "$venv/bin/pip" install -q "schemathesis>=4,<5"
fi
work=$(mktemp -d)
trap 'kill $(jobs -p) 2>/dev/null; wait 2>/dev/null; rm -rf "$work"' EXIT
port=$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
admin=$("$DS" token create --db "$work/st.db" --role admin --label schemathesis)
RUST_LOG=warn "$DS" serve --db "$work/st.db" --listen "127.0.0.1:$port" 2> "$work/server.log" &
url=http://127.0.0.1:$port
for _ in $(seq 100); do curl -sf "$url/healthz" > /dev/null && break; sleep 0.1; done
# one sweep of two runs, so that the id-taking routes also meet ids that exist
curl -sf -X POST -H "Authorization: Bearer $admin" -H 'Content-Type: application/json' \
  -d '{"name":"st","base":{"bed":{"width":0.026,"length":0.026,"height":0.022},"intruder":{"radius":0.0045,"height":0.008,"velocity":0.05}},"grid":{"material.friction_pp":[0.3,0.5]}}' \
  "$url/api/v1/sweeps" > /dev/null
set +e
"$venv/bin/schemathesis" --config-file tests/schemathesis.toml run "$url/api/v1/openapi.json" --url "$url" \
  -H "Authorization: Bearer $admin" --max-examples "$examples" \
  --phases examples,coverage,fuzzing --no-color --report junit --report-dir "$work/report" \
  --seed 1 2>&1 | tee "$work/out.txt"
rc=${PIPESTATUS[0]}
set -e
fivexx=$(grep -c ' 5[0-9][0-9] ' "$work/server.log" || true)
cases=$(sed -n 's/^ *\([0-9]*\) generated, .*/\1/p' "$work/out.txt" | tail -1)
ops=$(sed -n 's/^ *Tested: \([0-9]*\).*/\1/p' "$work/out.txt" | tail -1)
echo "schemathesis: exit $rc; ${cases:-0} test cases over ${ops:-0} operations; server 5xx log lines: $fivexx"
if grep -q "ERROR.*internal error" "$work/server.log"; then
  echo "the server logged internal errors:" >&2; grep "internal error" "$work/server.log" | head >&2
  exit 1
fi
exit "$rc"
