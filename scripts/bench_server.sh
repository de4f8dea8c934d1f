#!/usr/bin/env bash
# Server cost per session query, measured from outside the server: a separate `l2rsi serve`
# process on a fresh PostgreSQL database, `l2rsi bench sessions-load --url` driving it, and
#   - server CPU per query: utime + stime of the server (fields 14 and 15 of /proc/PID/stat)
#     before and after the load, divided by the queries answered;
#   - bytes written per query: the PostgreSQL WAL position (pg_current_wal_lsn) before and
#     after, divided by the queries (other writers to the same cluster add to it: run it on a
#     quiet machine); with DATABASE=sqlite (the server's own SQLite file instead of PostgreSQL)
#     the server's write_bytes in /proc/PID/io (the pages it dirtied: database and its WAL);
#   - the server's minor page faults per query (fresh memory from the kernel, zeroed page by page);
#   - database CPU per query (PostgreSQL): utime + stime of the backends serving the benchmark
#     database, the same way;
#   - database round trips and bytes each way per query (PostgreSQL): the segments and bytes of
#     the connections to its port, from `ss -ti` (counts noise cannot fake).
# Each figure is printed per run; RUNS (default 3) runs give the median.
# Usage: scripts/bench_server.sh [extra `serve` environment, e.g. L2RSI_ENCODER__THREADS=1]
# Environment: L2RSI_BIN (default target/release/l2rsi), SESSIONS (32), QUERIES (25 per session),
# REFINER (stpe), RUNS (3), DATABASE (postgres, or sqlite), PG (postgres://postgres@127.0.0.1:5432), MAP_TIF (a map raster to use
# instead of the generated city, e.g. var/li/satellite.tif of `sim world`); PERF=1 also records a `perf`
# profile of the server during the timed runs into var/bench-server/perf.data and prints its top.
# AGAINST=OTHER_BINARY measures two binaries side by side: a second server of OTHER_BINARY on the
# same database, each run's load sent to one then the other (every figure per load, labelled by
# binary), and at the end each server's CPU over all its loads and their ratio: one server per
# run drifts ±20 % on a shared 2-core VM, and the two servers of one run see the same drift.
# (OTHER_BINARY must accept the same settings and the database's migrations.)
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${L2RSI_BIN:-target/release/l2rsi}
. scripts/bench_lib.sh
SESSIONS=${SESSIONS:-32}
QUERIES=${QUERIES:-25}
REFINER=${REFINER:-stpe}
RUNS=${RUNS:-3}
PG=${PG:-postgres://postgres@127.0.0.1:5432}
require_bin bench_server
echo "cpu: $(cpu_line)"
W=var/bench-server
DB=l2rsi_bench_server
. scripts/bench_map.sh
bench_map "$@"
. scripts/serve_bg.sh
serve_pair bench_server
if [ "${DATABASE:-postgres}" = sqlite ]; then
  WRITTEN="written"
  lsn() { awk '/^write_bytes/ {print $2}' "/proc/$SERVER/io"; }
  bytes_between() { echo $(($2 - $1)); }
else
  WRITTEN="WAL"
  lsn() { psql -qtA "$PG/$DB" -c "SELECT pg_current_wal_lsn()"; }
  bytes_between() { psql -qtA "$PG/$DB" -c "SELECT pg_wal_lsn_diff('$2', '$1')"; }
  # "PID CPU-ticks" of each PostgreSQL backend serving the benchmark database (this psql's aside).
  db_cpu() {
    for pid in $(psql -qtA "$PG/$DB" -c "SELECT pid FROM pg_stat_activity WHERE datname = '$DB' AND pid <> pg_backend_pid()"); do
      [ -r "/proc/$pid/stat" ] && awk -v p="$pid" '{print p, $14 + $15}' "/proc/$pid/stat"
    done
  }
fi
[ "$(type -t db_cpu)" = function ] || db_cpu() { :; }
# Minor page faults of the server (field 10 of /proc/PID/stat): memory it takes fresh from the
# kernel, which zeroes every page of it.
faults() { awk '{print $10}' "/proc/$SERVER/stat"; }
# "PEER requests bytes-in bytes-out" of each TCP connection to PostgreSQL's port, as the database
# sees it: a request is a segment with data the client sent (sqlx sends each statement in one,
# and waits for its answer), so their count per query is the round trips per query.
PG_PORT=$(python3 -c "import sys, urllib.parse; print(urllib.parse.urlsplit(sys.argv[1]).port or 5432)" "$PG")
db_net() {
  ss -tinH state established "( sport = :$PG_PORT )" | awk '
    /^[0-9]/ {peer = $4}
    /data_segs_in/ {
      for (i = 1; i <= NF; i++) { split($i, kv, ":"); v[kv[1]] = kv[2] }
      print peer, v["data_segs_in"] + 0, v["bytes_received"] + 0, v["bytes_sent"] + 0
    }'
}
tck=$(getconf CLK_TCK)
n=$((SESSIONS * QUERIES))
# One warm-up run per server (the map is loaded and its index read on the first query).
for url in "${urls[@]}"; do
  "$BIN" bench sessions-load --url "$url" --key "$KEY" --map bench --raster "$TIF" \
    --sessions 4 --queries 5 --refiner "$REFINER" >/dev/null
done
ticks=()
perf_start
for run in $(seq "$RUNS"); do
 for i in "${!servers[@]}"; do
  SERVER=${servers[$i]}
  label=""
  [ ${#servers[@]} -gt 1 ] && label="${bins[$i]}: "
  c0=$(cpu); l0=$(lsn); d0=$(db_cpu); t0=$(db_net); f0=$(faults)
  out=$("$BIN" bench sessions-load --url "${urls[$i]}" --key "$KEY" --map bench --raster "$TIF" \
    --sessions "$SESSIONS" --queries "$QUERIES" --refiner "$REFINER" --seed "$run")
  c1=$(cpu); l1=$(lsn); d1=$(db_cpu); t1=$(db_net); f1=$(faults)
  ticks[i]=$(( ${ticks[i]:-0} + c1 - c0 ))
  wal=$(bytes_between "$l0" "$l1")
  echo -n "$label"
  python3 - "$c0" "$c1" "$tck" "$n" "$wal" "$WRITTEN" "$out" "$d0" "$d1" "$t0" "$t1" "$f0" "$f1" <<'EOF'
import sys
c0, c1, tck, n, wal = (float(v) for v in sys.argv[1:6])
summary = " ".join(l.strip() for l in sys.argv[7].splitlines() if "q/s" in l or "p50" in l)
# Database CPU: backends that appeared during the run started from nothing; one that ended
# during it is missed (the server's pool keeps its connections).
before, after = ({l.split()[0]: [float(v) for v in l.split()[1:]] for l in a.splitlines() if l.strip()}
                 for a in sys.argv[8:10])
def delta(before, after, k):
    return sum(v[k] - before.get(p, [0.0] * len(v))[k] for p, v in after.items())
db_text = f", database CPU {1000 * delta(before, after, 0) / tck / n:.2f} ms/query" if after else ""
before, after = ({l.split()[0]: [float(v) for v in l.split()[1:]] for l in a.splitlines() if l.strip()}
                 for a in sys.argv[10:12])
if after:
    db_text += (f", {delta(before, after, 0) / n:.1f} database round trips and "
                f"{delta(before, after, 1) / n / 1024:.1f} KiB to / {delta(before, after, 2) / n / 1024:.1f} KiB from it per query")
faults = (float(sys.argv[13]) - float(sys.argv[12])) / n
print(f"server CPU {1000 * (c1 - c0) / tck / n:.2f} ms/query, {faults:.0f} page faults/query{db_text}, {sys.argv[6]} {wal / n / 1024:.1f} KiB/query over {int(n)} queries; {summary}")
EOF
 done
done
SERVER=${servers[0]}
perf_stop
if [ ${#servers[@]} -gt 1 ]; then
  side_by_side "${ticks[0]}" "$((n * RUNS))" "${ticks[1]}" "$((n * RUNS))"
fi
