# Sourced by scripts/bench_server.sh and scripts/bench_replay.sh (needs BIN and W): serve_bg
# starts `$BIN serve` on a free port in the background (log in $W/server.log), stops it when the
# script exits, and sets SERVER (its pid) and URL; cpu prints the server's utime + stime in clock
# ticks (fields 14 and 15 of /proc/PID/stat).
serve_bg() {
  rm -f "$W/addr"
  "$BIN" serve --bind 127.0.0.1:0 --addr-file "$W/addr" 2> "$W/server.log" &
  SERVER=$!
  trap 'kill $SERVER 2>/dev/null || true' EXIT
  for _ in $(seq 300); do [ -s "$W/addr" ] && break; sleep 0.1; done
  URL="http://$(cat "$W/addr")"
}
cpu() { awk '{print $14 + $15}' "/proc/$SERVER/stat"; }
