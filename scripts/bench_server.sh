#!/usr/bin/env bash
# Server cost per session query, measured from outside the server: a separate `l2rsi serve`
# process on a fresh PostgreSQL database, `l2rsi bench sessions-load --url` driving it, and
#   - server CPU per query: utime + stime of the server (fields 14 and 15 of /proc/PID/stat)
#     before and after the load, divided by the queries answered;
#   - bytes written per query: the PostgreSQL WAL position (pg_current_wal_lsn) before and
#     after, divided by the queries (other writers to the same cluster add to it: run it on a
#     quiet machine); with DATABASE=sqlite (the server's own SQLite file instead of PostgreSQL)
#     the server's write_bytes in /proc/PID/io (the pages it dirtied: database and its WAL).
# Each figure is printed per run; RUNS (default 3) runs give the median.
# Usage: scripts/bench_server.sh [extra `serve` environment, e.g. L2RSI_ENCODER__THREADS=1]
# Environment: L2RSI_BIN (default target/release/l2rsi), SESSIONS (32), QUERIES (25 per session),
# REFINER (stpe), RUNS (3), DATABASE (postgres, or sqlite), PG (postgres://postgres@127.0.0.1:5432), MAP_TIF (a map raster to use
# instead of the generated city, e.g. var/li/satellite.tif of `sim world`); PERF=1 also records a `perf`
# profile of the server during the timed runs into var/bench-server/perf.data and prints its top.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${L2RSI_BIN:-target/release/l2rsi}
SESSIONS=${SESSIONS:-32}
QUERIES=${QUERIES:-25}
REFINER=${REFINER:-stpe}
RUNS=${RUNS:-3}
PG=${PG:-postgres://postgres@127.0.0.1:5432}
[ -x "$BIN" ] || { echo "bench_server: $BIN is missing (cargo build --release)" >&2; exit 1; }
W=var/bench-server
DB=l2rsi_bench_server
. scripts/bench_map.sh
bench_map "$@"
. scripts/serve_bg.sh
serve_bg
if [ "${DATABASE:-postgres}" = sqlite ]; then
  WRITTEN="written"
  lsn() { awk '/^write_bytes/ {print $2}' "/proc/$SERVER/io"; }
  bytes_between() { echo $(($2 - $1)); }
else
  WRITTEN="WAL"
  lsn() { psql -qtA "$PG/$DB" -c "SELECT pg_current_wal_lsn()"; }
  bytes_between() { psql -qtA "$PG/$DB" -c "SELECT pg_wal_lsn_diff('$2', '$1')"; }
fi
tck=$(getconf CLK_TCK)
n=$((SESSIONS * QUERIES))
# One warm-up run (the map is loaded and its index read on the first query).
"$BIN" bench sessions-load --url "$URL" --key "$KEY" --map bench --raster "$TIF" \
  --sessions 4 --queries 5 --refiner "$REFINER" >/dev/null
if [ "${PERF:-0}" = 1 ]; then
  perf record -F 999 -g -p "$SERVER" -o "$W/perf.data" 2>/dev/null &
  PERF_PID=$!
fi
for run in $(seq "$RUNS"); do
  c0=$(cpu); l0=$(lsn)
  out=$("$BIN" bench sessions-load --url "$URL" --key "$KEY" --map bench --raster "$TIF" \
    --sessions "$SESSIONS" --queries "$QUERIES" --refiner "$REFINER" --seed "$run")
  c1=$(cpu); l1=$(lsn)
  wal=$(bytes_between "$l0" "$l1")
  python3 - "$c0" "$c1" "$tck" "$n" "$wal" "$WRITTEN" "$out" <<'EOF'
import sys
c0, c1, tck, n, wal = (float(v) for v in sys.argv[1:6])
summary = " ".join(l.strip() for l in sys.argv[7].splitlines() if "q/s" in l or "p50" in l)
print(f"server CPU {1000 * (c1 - c0) / tck / n:.2f} ms/query, {sys.argv[6]} {wal / n / 1024:.1f} KiB/query over {int(n)} queries; {summary}")
EOF
done
if [ -n "${PERF_PID:-}" ]; then
  kill -INT "$PERF_PID"; wait "$PERF_PID" 2>/dev/null || true
  perf report -i "$W/perf.data" --no-children --sort dso,sym -g none --stdio 2>/dev/null | grep -v '^#' | grep -v '^$' | head -40
fi
