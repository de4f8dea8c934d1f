# Sourced by scripts/bench_server.sh and scripts/bench_replay.sh (needs BIN and W): serve_bg
# starts `$BIN serve` on a free port in the background (log in $W/server.log), stops it when the
# script exits, and sets SERVER (its pid) and URL; cpu [PID] prints the server's utime + stime in clock
# ticks (fields 14 and 15 of /proc/PID/stat); with PERF=1, perf_start and perf_stop record a
# `perf` profile of the server into $W/perf.data between them and print its top.
serve_bg() {
  rm -f "$W/addr"
  "$BIN" serve --bind 127.0.0.1:0 --addr-file "$W/addr" 2> "$W/server.log" &
  SERVER=$!
  trap 'kill $SERVER 2>/dev/null || true' EXIT
  # Up to 10 min: with a fresh index cache the server builds every map's index before it
  # listens (a whole-country map takes a minute or more on 2 cores).
  for _ in $(seq 6000); do
    [ -s "$W/addr" ] && break
    kill -0 "$SERVER" 2>/dev/null || { echo "serve_bg: the server exited:" >&2; tail -5 "$W/server.log" >&2; exit 1; }
    sleep 0.1
  done
  [ -s "$W/addr" ] || { echo "serve_bg: the server did not listen within 10 min" >&2; exit 1; }
  URL="http://$(cat "$W/addr")"
}
cpu() { awk '{print $14 + $15}' "/proc/${1:-$SERVER}/stat"; }
# `serve_pair SCRIPT`: serve_bg, then with AGAINST=OTHER_BINARY a second server of that binary
# (log in $W/against/server.log) on the same settings; sets the arrays servers, urls and bins
# (one or two entries) and leaves SERVER and URL at the first.
serve_pair() {
  serve_bg
  servers=("$SERVER") urls=("$URL") bins=("$BIN")
  [ -n "${AGAINST:-}" ] || return 0
  [ -x "$AGAINST" ] || { echo "$1: AGAINST=$AGAINST is not an executable" >&2; exit 1; }
  local w=$W bin=$BIN
  W=$W/against BIN=$AGAINST
  mkdir -p "$W"
  serve_bg
  W=$w BIN=$bin
  servers+=("$SERVER") urls+=("$URL") bins+=("$AGAINST")
  trap 'kill ${servers[*]} 2>/dev/null || true' EXIT
  SERVER=${servers[0]} URL=${urls[0]}
}
# `side_by_side TICKS_A QUERIES_A TICKS_B QUERIES_B`: each server's CPU per query over all its
# runs and their ratio (after serve_pair with two servers).
side_by_side() {
  python3 -c "
import sys
t, ta, na, tb, nb = map(float, sys.argv[1:6]); a, b = sys.argv[6:8]
ma, mb = 1000 * ta / t / na, 1000 * tb / t / nb
print(f'side by side: {a} {ma:.3f} ms/query, {b} {mb:.3f} ms/query over {int(na)} queries each; ratio {mb / ma:.3f}')
" "$(getconf CLK_TCK)" "$1" "$2" "$3" "$4" "${bins[0]}" "${bins[1]}"
}
perf_start() {
  [ "${PERF:-0}" = 1 ] || return 0
  perf record -F 999 -g -p "$SERVER" -o "$W/perf.data" 2>/dev/null &
  PERF_PID=$!
}
perf_stop() {
  [ -n "${PERF_PID:-}" ] || return 0
  kill -INT "$PERF_PID"; wait "$PERF_PID" 2>/dev/null || true
  perf report -i "$W/perf.data" --no-children --sort dso,sym -g none --stdio 2>/dev/null | grep -v '^#' | grep -v '^$' | head -40
}
