#!/usr/bin/env bash
# The accuracy benchmark (SPEC §6, issue 5): real OpenStreetMap geometry, simulated LiDAR drives,
# `l2rsi eval` on map databases S/M/L/G around a held-apart ~5 km test drive in Liechtenstein,
# plus cross-scene drives in Porto, Monaco and Munich. Deterministic for a given SEED.
#
# Usage: scripts/bench_accuracy.sh [MODEL.onnx]        (default: the configured encoder)
# Env:   SEED (1), OUT (var/bench), REPORT (reports/accuracy/<model name>),
#        TRAIN_KM (30: km of training drives written for training/), STEPS ("world drives maps eval"),
#        KEEP_MAPS (0; 1 skips importing a map the database already holds)
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/shared_dir.sh
scripts/setup.sh
cargo build --release --locked
BIN=$PWD/target/release/l2rsi
. scripts/bench_lib.sh
DATA=${L2RSI_DATA:-${L2RSI_SHARED_DIR:-../shared}/data/osm}
SEED=${SEED:-1}
OUT=${OUT:-var/bench}
TRAIN_KM=${TRAIN_KM:-30}
STEPS=${STEPS:-world drives maps eval}
MODEL=${1:-}
has() { [[ " $STEPS " == *" $1 "* ]]; }
if [ -n "$MODEL" ]; then
  export L2RSI_ENCODER__MODEL=$MODEL
fi
MODEL_NAME=$(model_name "${MODEL:-}")
REPORT=${REPORT:-reports/accuracy/$MODEL_NAME}
# One database per model: descriptors belong to the model that made them.
export L2RSI_DATABASE__URL=${L2RSI_DATABASE__URL:-sqlite://$OUT/$MODEL_NAME.db}
export L2RSI_INDEX__CACHE_DIR=${L2RSI_INDEX__CACHE_DIR:-$OUT/index}
export L2RSI_LOG__LEVEL=${L2RSI_LOG__LEVEL:-warn}
# Timings belong to the report a run writes; a run that writes none (STEPS="world drives", to
# build the worlds and drives other scripts use) keeps them beside its outputs.
if has maps || has eval; then
  mkdir -p "$OUT" "$REPORT"
  TIMES=$REPORT/timings.tsv
else
  mkdir -p "$OUT"
  TIMES=$OUT/timings.tsv
fi
: > "$TIMES.new"

# timed LABEL CMD…: runs CMD, records wall time and peak RSS into $TIMES.
timed() {
  local label=$1
  shift
  local log=$OUT/$label.time
  /usr/bin/time -f "%e %M" -o "$log" "$@"
  read -r secs kb < "$log"
  printf '%s\t%s s\t%s MB\n' "$label" "$secs" "$((kb / 1024))" | tee -a "$TIMES.new"
}


declare -A OSM=([liechtenstein]=liechtenstein-2024-03 [porto]=porto-2020 [monaco]=monaco-2016 [munich]=munchen-2020)

if has world; then
  for city in liechtenstein porto monaco munich; do
    if [ ! -f "$OUT/$city/satellite.tif" ]; then
      echo "== world: $city"
      timed "world-$city" "$BIN" sim world --osm "$DATA/${OSM[$city]}.osm.pbf" --out-dir "$OUT/$city" --seed "$SEED"
    fi
  done
fi

LI=$OUT/liechtenstein
DRIVES=$OUT/drives
if has drives; then
  mkdir -p "$DRIVES"
  if [ ! -f "$DRIVES/li-test/drive.json" ]; then
    echo "== test drive (5 km, Vaduz)"
    timed drive-li-test "$BIN" sim drive --world "$LI/world_drive.json" --out-dir "$DRIVES/li-test" \
      --length-m 5000 --seed $((SEED * 100 + 1)) --bbox-utm "$(box 800)" \
      --raster "$LI/satellite.tif" --side-by-side 6
  fi
  if [ ! -f "$DRIVES/li-dev/drive.json" ]; then
    echo "== development drive (2 km, Schaan)"
    timed drive-li-dev "$BIN" sim drive --world "$LI/world_drive.json" --out-dir "$DRIVES/li-dev" \
      --length-m 2000 --seed $((SEED * 100 + 2)) --bbox-utm "$DEV_BOX" --exclude-near "$DRIVES/li-test"
  fi
  for i in $(seq 1 $(((TRAIN_KM + 9) / 10))); do
    if [ ! -f "$DRIVES/li-train-$i/drive.json" ]; then
      echo "== training drive $i (10 km, ≥ 200 m from every test query)"
      timed "drive-li-train-$i" "$BIN" sim drive --world "$LI/world_drive.json" --out-dir "$DRIVES/li-train-$i" \
        --length-m 10000 --seed $((SEED * 100 + 10 + i)) --exclude-near "$DRIVES/li-test" "$DRIVES/li-dev"
    fi
  done
  for city in porto monaco munich; do
    if [ ! -f "$DRIVES/$city/drive.json" ]; then
      echo "== cross-scene drive: $city (2 km)"
      timed "drive-$city" "$BIN" sim drive --world "$OUT/$city/world_drive.json" --out-dir "$DRIVES/$city" \
        --length-m 2000 --seed $((SEED * 100 + 3))
    fi
  done
fi

# `import_map NAME RASTER [ARGS…]`: a timed import (its time and peak memory go to the timings
# file), skipped when KEEP_MAPS=1 and the database already holds NAME.
import_map() {
  local name=$1 raster=$2
  shift 2
  if [ "${KEEP_MAPS:-0}" = 1 ] && has_map "$name"; then
    echo "map $name: kept (KEEP_MAPS=1)"
    return
  fi
  timed "map-$name" "$BIN" map import "$raster" --name "$name" --replace "$@"
}

if has maps; then
  echo "== map databases ($L2RSI_DATABASE__URL)"
  import_map li-S "$LI/satellite.tif" --crop-utm "$(box 1000)"
  import_map li-M "$LI/satellite.tif" --crop-utm "$(box 1500)"
  import_map li-L "$LI/satellite.tif" --crop-utm "$(box 2000)"
  import_map li-G "$LI/satellite.tif"
  import_map li-dev "$LI/satellite.tif" --crop-utm "$DEV_BOX"
  for city in porto monaco munich; do
    import_map "$city" "$OUT/$city/satellite.tif"
  done
  "$BIN" map list | tee "$REPORT/maps.txt"
fi

if has eval; then
  for db in S M L G; do
    echo "== eval: test drive on li-$db"
    extra=()
    if [ "$db" = S ]; then extra=(--noise-table --noise-diagonal); fi
    "$BIN" eval --drive "$DRIVES/li-test" --map "li-$db" --out-dir "$REPORT/li-$db" --seed "$SEED" "${extra[@]}"
  done
  for city in porto monaco munich; do
    echo "== eval: cross-scene $city"
    "$BIN" eval --drive "$DRIVES/$city" --map "$city" --out-dir "$REPORT/$city" --seed "$SEED"
  done
  if [ -d "$DRIVES/li-test/side_by_side" ]; then
    mkdir -p "$REPORT/side_by_side"
    cp "$DRIVES"/li-test/side_by_side/*.png "$REPORT/side_by_side/"
  fi
  python3 scripts/accuracy_summary.py "$REPORT" > "$REPORT/README.md"
  echo "== summary: $REPORT/README.md"
  cat "$REPORT/README.md"
fi
if [ -s "$TIMES.new" ]; then
  cat "$TIMES.new" >> "$TIMES"
fi
rm -f "$TIMES.new"
