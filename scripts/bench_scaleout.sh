#!/usr/bin/env bash
# Replicas behind HAProxy on this machine: REPLICAS `l2rsi serve` processes (maps in a fresh
# PostgreSQL database, sessions there or on Redis) behind deploy/haproxy.cfg, driven by
# `l2rsi bench sessions-load --url <haproxy>`. Per run it prints throughput and latency, the
# server CPU per query (utime + stime of all replicas from /proc/PID/stat), the PostgreSQL WAL
# bytes per query and, with Redis, the bytes sent to Redis and the Redis commands per query
# (INFO stats / commandstats deltas; the Redis must be otherwise quiet).
# Usage: REPLICAS=2 STORE=redis://127.0.0.1:6379 scripts/bench_scaleout.sh
# Environment: L2RSI_BIN (target/release/l2rsi), REPLICAS (1), STORE ("" = sessions in
# PostgreSQL), SESSIONS (32), QUERIES (25), RUNS (3), RATE_HZ (0 = closed loop; e.g. 1 with
# SESSIONS=250 for the open-loop fleet), PG (postgres://postgres@127.0.0.1:5432),
# plus any L2RSI_* setting for the replicas.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${L2RSI_BIN:-target/release/l2rsi}
. scripts/bench_lib.sh
REPLICAS=${REPLICAS:-1}
STORE=${STORE:-}
SESSIONS=${SESSIONS:-32}
QUERIES=${QUERIES:-25}
RUNS=${RUNS:-3}
RATE_HZ=${RATE_HZ:-0}
PG=${PG:-postgres://postgres@127.0.0.1:5432}
require_bin bench_scaleout
echo "cpu: $(cpu_line)"
command -v haproxy >/dev/null || { echo "bench_scaleout: haproxy is missing (apt-get install haproxy)" >&2; exit 1; }
W=var/bench-scaleout
DB=l2rsi_bench_scaleout
export L2RSI_SESSIONS__STORE="$STORE"
. scripts/bench_map.sh
bench_map
port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'; }
PIDS=()
ADDRS=()
cleanup() { kill "${PIDS[@]}" 2>/dev/null || true; }
trap cleanup EXIT
for i in $(seq "$REPLICAS"); do
  a="127.0.0.1:$(port)"
  "$BIN" serve --bind "$a" 2> "$W/replica$i.log" &
  PIDS+=($!)
  ADDRS+=("$a")
done
# With one replica both backend lines name it (the configuration has two).
R1=${ADDRS[0]}
R2=${ADDRS[1]:-${ADDRS[0]}}
LB="127.0.0.1:$(port)"
L2RSI_BALANCER_BIND=$LB L2RSI_REPLICA_1=$R1 L2RSI_REPLICA_2=$R2 L2RSI_CHECK_INTER=1s \
  haproxy -db -f deploy/haproxy.cfg 2> "$W/haproxy.log" &
HAPROXY=$!
PIDS+=($HAPROXY)
for _ in $(seq 300); do curl -fs "http://$LB/readyz" >/dev/null 2>&1 && break; sleep 0.1; done
URL="http://$LB"
tck=$(getconf CLK_TCK)
cpu() { local t=0; for p in "${PIDS[@]:0:$REPLICAS}"; do t=$((t + $(awk '{print $14 + $15}' "/proc/$p/stat"))); done; echo $t; }
lsn() { psql -qtA "$PG/$DB" -c "SELECT pg_current_wal_lsn()"; }
redis_hostport() { python3 -c 'import sys,urllib.parse as u; p=u.urlparse(sys.argv[1]); print(p.hostname, p.port or 6379)' "$STORE"; }
redis_stats() {
  [ -n "$STORE" ] || { echo "0 0"; return; }
  read -r h p < <(redis_hostport)
  redis-cli -h "$h" -p "$p" info stats | awk -F: '/total_net_input_bytes/ {b=$2} /total_commands_processed/ {c=$2} END {printf "%d %d\n", b, c}'
}
n=$((SESSIONS * QUERIES))
"$BIN" bench sessions-load --url "$URL" --key "$KEY" --map bench --raster "$TIF" --sessions 4 --queries 5 >/dev/null
echo "bench_scaleout: $REPLICAS replica(s), sessions in ${STORE:-PostgreSQL}, $SESSIONS sessions x $QUERIES queries per run"
for run in $(seq "$RUNS"); do
  c0=$(cpu); l0=$(lsn); read -r rb0 rc0 < <(redis_stats)
  out=$("$BIN" bench sessions-load --url "$URL" --key "$KEY" --map bench --raster "$TIF" \
    --sessions "$SESSIONS" --queries "$QUERIES" --seed "$run" --rate-hz "$RATE_HZ")
  c1=$(cpu); l1=$(lsn); read -r rb1 rc1 < <(redis_stats)
  wal=$(psql -qtA "$PG/$DB" -c "SELECT pg_wal_lsn_diff('$l1', '$l0')")
  python3 - "$c0" "$c1" "$tck" "$n" "$wal" "$rb0" "$rb1" "$rc0" "$rc1" "$out" <<'PY'
import sys
c0, c1, tck, n, wal, rb0, rb1, rc0, rc1 = (float(v) for v in sys.argv[1:10])
summary = " ".join(l.strip() for l in sys.argv[10].splitlines() if "q/s" in l or "p50" in l or "errors" in l)
redis = f", Redis {(rb1 - rb0) / n / 1024:.1f} KiB and {(rc1 - rc0) / n:.1f} commands/query" if rc1 > rc0 else ""
print(f"server CPU {1000 * (c1 - c0) / tck / n:.2f} ms/query, WAL {wal / n / 1024:.1f} KiB/query{redis}; {summary}")
PY
done
