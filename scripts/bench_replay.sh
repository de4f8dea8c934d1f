#!/usr/bin/env bash
# Server CPU per KITTI-cloud session query, measured from outside the server: `l2rsi serve` on
# an existing database (a map already imported), `l2rsi replay --rate-hz 0` posting a simulated
# drive's clouds (KITTI .bin + .label, multipart) as fast as the server answers, and the
# server's utime + stime (fields 14 and 15 of /proc/PID/stat) before and after each run, divided
# by the queries. One session per run; RUNS (3) runs, each printed.
# Usage: scripts/bench_replay.sh DATABASE_URL MAP DRIVE_DIR [KEY=VALUE serve settings …]
# Environment: L2RSI_BIN (target/release/l2rsi), RUNS (3), LIMIT (all the drive's queries),
# L2RSI_INDEX__CACHE_DIR (var/bench-replay/index); PERF=1 also records a `perf` profile of the
# server during the timed runs into var/bench-replay/perf.data and prints its top.
# AGAINST=OTHER_BINARY measures two binaries side by side: a second server of OTHER_BINARY on
# the same database, the runs alternated between the two (A, B, A, B, …), and at the end each
# server's CPU over all its runs and their ratio. One server per run drifts ±20 % from run to
# run on a shared 2-core VM; the two servers of one run see the same drift. (OTHER_BINARY must
# accept the same settings and the database's migrations.)
# Example (reports/throughput.md): a 2.2 km crop of the Liechtenstein world around Vaduz and a
# 1.5 km drive through it, see the KITTI section there.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${L2RSI_BIN:-target/release/l2rsi}
. scripts/bench_lib.sh
RUNS=${RUNS:-3}
[ $# -ge 3 ] || { sed -n '2,10p' "$0" >&2; exit 2; }
DB=$1 MAP=$2 DRIVE=$3
shift 3
require_bin bench_replay
echo "cpu: $(cpu_line)"
W=var/bench-replay
mkdir -p "$W"
# The index cache of the database's maps: the caller's (e.g. the benchmark's var/bench/index,
# already built), else a fresh one, in which case the server builds every map's index first.
export L2RSI_DATABASE__URL="$DB" L2RSI_INDEX__CACHE_DIR="${L2RSI_INDEX__CACHE_DIR:-$W/index}" L2RSI_AUTH__REQUESTS_PER_S=0 L2RSI_LOG=warn
for kv in "$@"; do export "${kv?}"; done
KEY=$("$BIN" key create --name "bench-replay" --scope query 2>/dev/null | tail -1)
. scripts/serve_bg.sh
serve_pair bench_replay
limit=()
[ -n "${LIMIT:-}" ] && limit=(--limit "$LIMIT")
# Warm-up: the map is loaded and its index read on the first query.
for url in "${urls[@]}"; do
  "$BIN" replay --server "$url" --map "$MAP" --key "$KEY" --rate-hz 0 --limit 5 "$DRIVE" >/dev/null
done
tck=$(getconf CLK_TCK)
ticks=() queries=()
perf_start
for _ in $(seq "$RUNS"); do
  for i in "${!servers[@]}"; do
    c0=$(cpu "${servers[$i]}")
    out=$("$BIN" replay --server "${urls[$i]}" --map "$MAP" --key "$KEY" --rate-hz 0 "${limit[@]}" "$DRIVE" 2>&1)
    c1=$(cpu "${servers[$i]}")
    # replay's last line: "N queries; estimate within 30 m … for P % of them …"
    summary=$(tail -1 <<<"$out")
    n=${summary%% queries*}
    [[ "$n" =~ ^[0-9]+$ ]] && [ "$n" -gt 0 ] || { echo "bench_replay: replay said: $summary" >&2; exit 1; }
    ticks[i]=$(( ${ticks[i]:-0} + c1 - c0 )) queries[i]=$(( ${queries[i]:-0} + n ))
    label=""
    [ ${#servers[@]} -gt 1 ] && label="${bins[$i]}: "
    python3 -c "import sys; c0, c1, t, n = map(float, sys.argv[1:5]); print(f'{sys.argv[6]}server CPU {1000 * (c1 - c0) / t / n:.2f} ms/query over {int(n)} queries; {sys.argv[5]}')" \
      "$c0" "$c1" "$tck" "$n" "${summary#*; }" "$label"
  done
done
perf_stop
if [ ${#servers[@]} -gt 1 ]; then
  side_by_side "${ticks[0]}" "${queries[0]}" "${ticks[1]}" "${queries[1]}"
fi
