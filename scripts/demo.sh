#!/usr/bin/env bash
# The README's demo: builds l2rsi, turns the real OpenStreetMap extract of central Munich into a
# 0.5 m/px semantic map, simulates a LiDAR drive through it, imports the map, serves it with the
# dashboard, localises one BEV, then replays the drive through the HTTP API so the dashboard
# shows the vehicle localise live.
# Usage: scripts/demo.sh [--no-serve]   (L2RSI_SERVER__BIND overrides the address;
#        L2RSI_DEMO_RATE_HZ the replay pace, default 4 queries/s)
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/shared_dir.sh
scripts/setup.sh
cargo build --release --locked
BIN=target/release/l2rsi
OSM=${L2RSI_DEMO_OSM:-${L2RSI_SHARED_DIR:-../shared}/data/osm/munchen-2020.osm.pbf}
NAME=${L2RSI_DEMO_MAP:-munich}
OUT=var/demo/$NAME
if [ ! -f "$OSM" ]; then
  echo "demo: $OSM is missing (the shared data folder sits beside the repository)" >&2
  exit 1
fi
export L2RSI_DATABASE__URL=${L2RSI_DATABASE__URL:-sqlite://var/demo/l2rsi.db}
export L2RSI_INDEX__CACHE_DIR=${L2RSI_INDEX__CACHE_DIR:-var/demo/index}
BIND=${L2RSI_SERVER__BIND:-127.0.0.1:8080}

if [ ! -f "$OUT/satellite.tif" ]; then
  echo "== 1/6 OpenStreetMap → 2.5D world → satellite-view semantic raster ($OSM)"
  "$BIN" sim world --osm "$OSM" --out-dir "$OUT"
fi
if [ ! -f "$OUT/drive/drive.json" ]; then
  echo "== 2/6 a 1.5 km ray-cast LiDAR drive through the drive-time world (OS1-64, odometry drift, ±10° compass)"
  "$BIN" sim drive --world "$OUT/world_drive.json" --out-dir "$OUT/drive" --length-m 1500 --seed 7
fi
echo "== 3/6 importing $OUT/satellite.tif as map '$NAME' (submaps, descriptors, dashboard tiles)"
"$BIN" map import "$OUT/satellite.tif" --name "$NAME" --replace
"$BIN" map list
echo "== 4/6 API keys (stored as hashes; shown once)"
READ_KEY=$("$BIN" key create --name demo-dashboard --scope read)
QUERY_KEY=$("$BIN" key create --name demo-vehicle --scope query)
echo "  dashboard (read):  $READ_KEY"
echo "  vehicle  (query):  $QUERY_KEY"

echo "== 5/6 a query: a heading-up BEV cut from the map at a random road position"
TRUTH=$("$BIN" bev cut "$OUT/satellite.tif" --seed 42 --out var/demo/query.png)
echo "ground truth: $TRUTH"
YAW=$(python3 -c 'import json,sys; print(json.loads(sys.argv[1])["yaw"])' "$TRUTH")

echo "== 6/6 serving on http://$BIND"
"$BIN" serve --bind "$BIND" --addr-file var/demo/addr 2> var/demo/server.log &
SERVER=$!
trap 'kill $SERVER 2>/dev/null || true' EXIT
for _ in $(seq 600); do
  [ -s var/demo/addr ] && break
  kill -0 $SERVER 2>/dev/null || break
  sleep 0.1
done
if [ ! -s var/demo/addr ]; then
  echo "demo: the server did not start; its log:" >&2
  cat var/demo/server.log >&2
  exit 1
fi
ADDR=$(cat var/demo/addr)
rm -f var/demo/addr
CURL="curl -s -H 'authorization: Bearer $QUERY_KEY' -F image=@var/demo/query.png -F 'query={\"yaw\": $YAW, \"top_n\": 5}' http://$ADDR/v1/maps/$NAME/localize"
echo "\$ $CURL"
eval "$CURL" > var/demo/answer.json
python3 - "$TRUTH" var/demo/answer.json <<'PY'
import json, math, sys
truth = json.loads(sys.argv[1])
answer = json.load(open(sys.argv[2]))
for c in answer["candidates"]:
    d = math.hypot(c["easting"] - truth["easting"], c["northing"] - truth["northing"])
    print(f"  #{c['rank']}  similarity {c['similarity']:.3f}  E {c['easting']:.0f} N {c['northing']:.0f}"
          f"  ({c['lat']:.5f}, {c['lon']:.5f})  {d:.0f} m from the truth")
print("  timings (ms):", answer["timings"])
PY
echo
echo "Try it yourself:"
echo "  $CURL"
echo
echo "Dashboard (open it now, then watch the drive):"
echo "  http://$ADDR/#/sessions/$NAME?key=$READ_KEY"
echo "  http://$ADDR/#/map/$NAME?key=$READ_KEY"
echo "Metrics: http://$ADDR/metrics    Server log (one line per request): var/demo/server.log"
echo
echo "== replaying the drive through the HTTP API (one point-cloud submap every 5 m)"
"$BIN" replay "$OUT/drive" --server "http://$ADDR" --map "$NAME" --key "$QUERY_KEY" \
  --rate-hz "${L2RSI_DEMO_RATE_HZ:-4}"
if [ "${1:-}" = "--no-serve" ]; then exit 0; fi
echo "Serving until Ctrl-C (the dashboard keeps the session for an hour)."
wait $SERVER
