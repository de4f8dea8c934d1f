#!/usr/bin/env bash
# Issue 17's benchmark for one encoder, every row over SEEDS (four) drive seeds, means with min
# and max (scripts/summarize_seeds.py) and where stpe-recover's wrong answers are
# (scripts/wrong_answers.py), written to var/bench/seeds/<model>/robust.md and to
# reports/accuracy/robust/<model>.md (unless that holds rows this run's table lacks):
#   - the test routes around Vaduz on S, M, L and G (OS1-64, the training sensor), and the same
#     routes driven with the HDL-64E, VLP-32C and OS1-128 presets on S and G;
#   - the cross-scene cities (Porto, Monaco, Munich) and the rural tests (Andorra, and the
#     south of Liechtenstein, held back from the models trained on Andorra; CITIES picks);
#   - a tiny map (±90 m around the Vaduz centre, 49 submaps) and a small one (±250 m, 376
#     submaps): refined against single queries;
#   - a roads-only map and world (`sim world --no-buildings`, 6 × 6 km around Vaduz, map S), and
#     the whole country roads-only (world and map, 77,640 submaps; step roads-country);
#   - the gap table (scripts/bench_gap.sh).
# Drives are shared by every model (made once, under var/bench/drives and var/bench/gap). They
# are KITTI clouds and large: a 5 km OS1-64 route is 2.1 GB (HDL-64E 1.8, VLP-32C 1.7), a 2 km city
# route 0.6–0.8 GB, so the whole benchmark needs ≈ 65 GB of free disk (measured 2026-12-21: a
# run beside twelve seeds' drives of bench_seeds.sh filled the disk); drop drives with
# `rm -r var/bench/drives/<name>` once their reports are written.
# Usage: scripts/bench_robust.sh [MODEL.onnx]   (default: the configured encoder)
# Env: SEEDS ("1 2 3 4"), SENSORS ("hdl64e vlp32c os1-128"), STEPS ("maps seeds sensors cities
#      tiny roads roads-country gap"), CITIES ("porto monaco munich andorra li-south"; leave
#      andorra out for a model trained on it, e.g. the default v4-small), OUT (var/bench),
#      KEEP_MAPS (1: the maps step keeps the maps the model's database holds; 0 re-imports them).
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/shared_dir.sh
cargo build --release --locked
BIN=$PWD/target/release/l2rsi
. scripts/bench_lib.sh
OUT=${OUT:-var/bench}
export SEEDS=${SEEDS:-1 2 3 4}
SENSORS=${SENSORS:-hdl64e vlp32c os1-128}
STEPS=${STEPS:-maps seeds sensors cities tiny roads roads-country gap}
CITIES=${CITIES:-porto monaco munich andorra li-south}
# A caller's `STEPS=sensors scripts/bench_robust.sh` exports it; bench_seeds.sh reads STEPS too and
# would then drive without evaluating, so it stays this script's own. CITIES likewise: exported,
# it would make the seeds and sensors steps drive and evaluate every city too (with each sensor
# ≈ 34 GB of drives more); only the cities step passes it on.
export -n STEPS CITIES
has() { [[ " $STEPS " == *" $1 "* ]]; }
MODEL=${1:-}
if [ -n "$MODEL" ]; then export L2RSI_ENCODER__MODEL=$MODEL; fi
MODEL_NAME=$(model_name "${MODEL:-}")
export L2RSI_DATABASE__URL=${L2RSI_DATABASE__URL:-sqlite://$OUT/$MODEL_NAME.db}
export L2RSI_INDEX__CACHE_DIR=${L2RSI_INDEX__CACHE_DIR:-$OUT/index-$MODEL_NAME}
export L2RSI_LOG__LEVEL=${L2RSI_LOG__LEVEL:-warn}
SEEDREPORT=$OUT/seeds/$MODEL_NAME
export REPORT=$SEEDREPORT
mkdir -p reports/accuracy/robust

if has maps; then
  # S, M, L, G, the development map and the cross-scene cities (skips the worlds and drives);
  # maps this model's database already holds are kept (KEEP_MAPS=0 re-imports them).
  KEEP_MAPS=${KEEP_MAPS:-1} OUT=$OUT STEPS=maps REPORT=$OUT/maps-$MODEL_NAME scripts/bench_accuracy.sh "${MODEL:-}" >/dev/null
fi
if has seeds; then OUT=$OUT MAPS="li-S li-M li-L li-G" scripts/bench_seeds.sh >/dev/null; fi
if has sensors; then
  for s in $SENSORS; do OUT=$OUT MAPS="li-S li-G" SENSOR=$s scripts/bench_seeds.sh >/dev/null; done
fi
if has cities; then OUT=$OUT MAPS="" CITIES="$CITIES" scripts/bench_seeds.sh >/dev/null; fi
if has tiny; then
  for size in tiny:90 small:250; do
    m=li-${size%%:*}
    has_map "$m" \
      || "$BIN" map import "$OUT/liechtenstein/satellite.tif" --name "$m" --replace --crop-utm "$(box "${size##*:}")" >/dev/null
    for s in $SEEDS; do
      "$BIN" eval --drive "$OUT/drives/li-test-route-$s" --map "$m" --out-dir "$SEEDREPORT/$m/seed-$s" --seed "$s" >/dev/null
    done
  done
fi
if has roads; then
  R=$OUT/roads-only
  [ -f "$R/satellite.tif" ] || "$BIN" sim world --osm "${L2RSI_SHARED_DIR:-../shared}/data/osm/liechtenstein-2024-03.osm.pbf" \
    --out-dir "$R" --seed 1 --bbox-utm "$(box 3000)" --epsg 32632 --no-buildings >/dev/null
  has_map "roads-only" \
    || "$BIN" map import "$R/satellite.tif" --name roads-only --replace --crop-utm "$(box 1000)" >/dev/null
  for s in $SEEDS; do
    d=$OUT/drives/roads-only-route-$s
    [ -f "$d/drive.json" ] || "$BIN" sim drive --world "$R/world_drive.json" --out-dir "$d" --length-m 5000 \
      --seed $((s * 100 + 1)) --bbox-utm "$(box 800)" --route shortest-paths >/dev/null
    "$BIN" eval --drive "$d" --map roads-only --out-dir "$SEEDREPORT/roads-only/seed-$s" --seed "$s" >/dev/null
  done
fi
if has roads-country; then
  R=$OUT/roads-only-G
  [ -f "$R/satellite.tif" ] || "$BIN" sim world --osm "${L2RSI_SHARED_DIR:-../shared}/data/osm/liechtenstein-2024-03.osm.pbf" \
    --out-dir "$R" --seed 1 --no-buildings >/dev/null
  has_map "roads-only-G" || "$BIN" map import "$R/satellite.tif" --name roads-only-G --replace >/dev/null
  for s in $SEEDS; do
    d=$OUT/drives/roads-only-G-route-$s
    [ -f "$d/drive.json" ] || "$BIN" sim drive --world "$R/world_drive.json" --out-dir "$d" --length-m 5000 \
      --seed $((s * 100 + 1)) --bbox-utm "$(box 800)" --route shortest-paths >/dev/null
    "$BIN" eval --drive "$d" --map roads-only-G --out-dir "$SEEDREPORT/roads-only-G/seed-$s" --seed "$s" >/dev/null
  done
fi
if has gap; then OUT=$OUT REPORT=$OUT/gap/report-$MODEL_NAME scripts/bench_gap.sh >/dev/null; fi

rows=()
for m in li-S li-M li-L li-G; do
  [ -d "$SEEDREPORT/$m" ] && rows+=("$m=$SEEDREPORT/$m")
  for s in $SENSORS; do [ -d "$SEEDREPORT/$m-$s" ] && rows+=("$m $s=$SEEDREPORT/$m-$s"); done
done
for m in porto monaco munich andorra li-south li-tiny li-small roads-only roads-only-G; do [ -d "$SEEDREPORT/$m" ] && rows+=("$m=$SEEDREPORT/$m"); done
for g in "$OUT"/gap/report-"$MODEL_NAME"/gap-*; do [ -d "$g" ] && rows+=("$(basename "$g")=$g"); done
TABLE=$SEEDREPORT/robust.md
{
  echo "# $MODEL_NAME: robustness benchmark (scripts/bench_robust.sh, $(echo "$SEEDS" | wc -w) drive seeds per row)"
  echo
  # Only this run's seeds: bench_seeds.sh may have added others to the same folders.
  python3 scripts/summarize_seeds.py --seeds "${SEEDS// /,}" "${rows[@]}"
  echo
  echo "## Where stpe-recover's wrong answers are (scripts/wrong_answers.py)"
  echo
  python3 scripts/wrong_answers.py --seeds "${SEEDS// /,}" "${rows[@]}"
} | tee "$TABLE"
# The committed report is replaced only by a table that holds every row it had: a run of some
# STEPS on a fresh var/ measures only those rows, and must not drop the others from reports/.
COMMITTED=reports/accuracy/robust/$MODEL_NAME.md
map_rows() { awk -F' [|] ' '/^[|] / && $1 !~ /^[|] map( |$)/ && $1 !~ /^[|]---/ { print $1 }' "$1" | sort -u; }
missing=""
[ -f "$COMMITTED" ] && missing=$(comm -23 <(map_rows "$COMMITTED") <(map_rows "$TABLE") | sed 's/^| //' | paste -sd, -)
if [ -n "$missing" ]; then
  echo "bench_robust: $TABLE lacks rows of $COMMITTED ($missing); not replacing it" >&2
else
  cp "$TABLE" "$COMMITTED"
fi
