#!/usr/bin/env bash
# The README's demo: builds l2rsi, turns the real OpenStreetMap extract of central Munich into a
# 0.5 m/px semantic map, imports it, serves it, and localises a BEV cut from that map.
# Usage: scripts/demo.sh [--no-serve]   (L2RSI_SERVER__BIND overrides the address)
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
cargo build --release --locked
BIN=target/release/l2rsi
OSM=${L2RSI_DEMO_OSM:-../shared/data/osm/munchen-2020.osm.pbf}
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
  echo "== 1/4 OpenStreetMap → 2.5D world → satellite-view semantic raster ($OSM)"
  "$BIN" sim world --osm "$OSM" --out-dir "$OUT"
fi
echo "== 2/4 importing $OUT/satellite.tif as map '$NAME'"
"$BIN" map import "$OUT/satellite.tif" --name "$NAME" --replace
"$BIN" map list

echo "== 3/4 a query: a heading-up BEV cut from the map at a random road position"
TRUTH=$("$BIN" bev cut "$OUT/satellite.tif" --seed 42 --out var/demo/query.png)
echo "ground truth: $TRUTH"
YAW=$(python3 -c 'import json,sys; print(json.loads(sys.argv[1])["yaw"])' "$TRUTH")

echo "== 4/4 serving on http://$BIND"
"$BIN" serve --bind "$BIND" --addr-file var/demo/addr &
SERVER=$!
trap 'kill $SERVER 2>/dev/null || true' EXIT
for _ in $(seq 600); do [ -s var/demo/addr ] && break; sleep 0.1; done
ADDR=$(cat var/demo/addr)
rm -f var/demo/addr
CURL="curl -s -F image=@var/demo/query.png -F 'query={\"yaw\": $YAW, \"top_n\": 5}' http://$ADDR/v1/maps/$NAME/localize"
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
if [ "${1:-}" = "--no-serve" ]; then exit 0; fi
echo "Serving until Ctrl-C."
wait $SERVER
