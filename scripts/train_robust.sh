#!/usr/bin/env bash
# Issue 17: the sensor-robust encoder (models/$NAME.onnx and its int8 quantisation).
#   1. the benchmark's worlds and test drives (bench_accuracy.sh, bench_seeds.sh), so that
#      training stays away from every test drive;
#   2. training drives that draw a new simulated LiDAR every 100 m (`sim drive
#      --randomise-sensor-every-m`: beams 16–128, any preset's field of view ±3°, 512–2048
#      columns, range 60–120 m, mounting height 1.5–2.2 m, label accuracy 0.80–0.95) in two
#      regions: Liechtenstein (≥ 200 m from every test query) and Baltimore (a US street grid with
#      few mapped buildings). Andorra is the rural *test* and the cross-scene cities are never
#      trained on;
#      With ANDORRA_DRIVES > 0 a third region, Andorra (the valley towns of the old rural test:
#      then the rural test is Liechtenstein's south, LI_SOUTH_BOX of bench_lib.sh, and
#      HOLD_BACK=1 keeps every query and map submap within 200 m of it out of the export);
#   3. one `dataset export` per region, merged by training/train.py (one region per UTM zone);
#   4. training with the road-layout augmentation (`--drop-buildings-p`), export, SHA-256,
#      static int8 quantisation calibrated on the Liechtenstein training BEVs and submaps.
# Usage: scripts/train_robust.sh [--data-only]
# Env: OUT (var/bench), NAME (l2rsi-cnn-v3), EPOCHS (12), LI_DRIVES (3), BAL_DRIVES (2),
#      ANDORRA_DRIVES (0), HOLD_BACK (0; 1 = Liechtenstein's south is never exported), RANDOMISE_EVERY_M
#      (100), GAP_SEVERITIES (none; e.g. "1 2": the map-side gap augmentation, step 3b),
#      TRAIN_ARGS (extra train.py arguments), DEVICE (cpu)
# Prints the dataset folders of the regions, one per line, as its last output with --data-only,
# then one CLEAN=GAP line per older map of step 3b.
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/shared_dir.sh
OUT=${OUT:-var/bench}
NAME=${NAME:-l2rsi-cnn-v3}
EPOCHS=${EPOCHS:-12}
LI_DRIVES=${LI_DRIVES:-3}
BAL_DRIVES=${BAL_DRIVES:-2}
AND_DRIVES=${ANDORRA_DRIVES:-0}
HOLD_BACK=${HOLD_BACK:-0}
GAP_SEVERITIES=${GAP_SEVERITIES:-}
EVERY=${RANDOMISE_EVERY_M:-100}
RUN=var/runs/$NAME
BIN=target/release/l2rsi
. scripts/bench_lib.sh
DATA=${L2RSI_SHARED_DIR:-../shared}/data/osm
DRIVES=$OUT/drives
export L2RSI_LOG__LEVEL=${L2RSI_LOG__LEVEL:-warn}

# 1. Worlds and every test drive (Vaduz test drive, Schaan development drive, the route seeds).
OUT=$OUT STEPS="world drives" TRAIN_KM=0 scripts/bench_accuracy.sh
OUT=$OUT STEPS=drives scripts/bench_seeds.sh
tests=("$DRIVES/li-test" "$DRIVES/li-dev")
for d in "$DRIVES"/li-test-route-*; do tests+=("$d"); done
BAL=$OUT/baltimore
[ -f "$BAL/satellite.tif" ] || "$BIN" sim world --osm "$DATA/baltimore-2020.osm.pbf" --out-dir "$BAL" --seed 1

# 2. Sensor-randomised training drives.
li_train=()
for i in $(seq 1 "$LI_DRIVES"); do
  d=$DRIVES/li-rtrain-$i
  [ -f "$d/drive.json" ] || "$BIN" sim drive --world "$OUT/liechtenstein/world_drive.json" --out-dir "$d" \
    --length-m 10000 --seed $((120 + i)) --randomise-sensor-every-m "$EVERY" --exclude-near "${tests[@]}"
  li_train+=(--train "$d")
done
bal_train=()
for i in $(seq 1 "$BAL_DRIVES"); do
  d=$DRIVES/bal-rtrain-$i
  [ -f "$d/drive.json" ] || "$BIN" sim drive --world "$BAL/world_drive.json" --out-dir "$d" \
    --length-m 10000 --seed $((130 + i)) --randomise-sensor-every-m "$EVERY"
  bal_train+=(--train "$d")
done
AND=$OUT/andorra
and_train=()
if [ "$AND_DRIVES" -gt 0 ]; then
  [ -f "$AND/satellite.tif" ] || "$BIN" sim world --osm "$DATA/andorra-2020.osm.pbf" --out-dir "$AND" --seed 1 \
    --bbox "$ANDORRA_BBOX"
  # Routes between distant points: a random walk would circle one village.
  for i in $(seq 1 "$AND_DRIVES"); do
    d=$DRIVES/and-rtrain-$i
    [ -f "$d/drive.json" ] || "$BIN" sim drive --world "$AND/world_drive.json" --out-dir "$d" \
      --length-m 10000 --seed $((140 + i)) --route shortest-paths --randomise-sensor-every-m "$EVERY"
    and_train+=(--train "$d")
  done
fi

# 3. One dataset per region (no map submap or query within 200 m of a test query).
excl=()
for d in "${tests[@]}"; do [ "$d" = "$DRIVES/li-dev" ] || excl+=(--exclude-near "$d"); done
if [ "$HOLD_BACK" = 1 ]; then excl+=(--exclude-bbox-utm "$LI_SOUTH_BOX"); fi
LI_DATA=$OUT/train-data-$NAME-li
BAL_DATA=$OUT/train-data-$NAME-baltimore
[ -f "$LI_DATA/queries.json" ] || "$BIN" dataset export --raster "$OUT/liechtenstein/satellite.tif" "${li_train[@]}" \
  --val "$DRIVES/li-dev" "${excl[@]}" --exclude-radius-m 200 --margin-m 100 --out "$LI_DATA"
[ -f "$BAL_DATA/queries.json" ] || "$BIN" dataset export --raster "$BAL/satellite.tif" "${bal_train[@]}" \
  --margin-m 100 --out "$BAL_DATA"
datasets=("$LI_DATA" "$BAL_DATA")
if [ "$AND_DRIVES" -gt 0 ]; then
  AND_DATA=$OUT/train-data-$NAME-andorra
  [ -f "$AND_DATA/queries.json" ] || "$BIN" dataset export --raster "$AND/satellite.tif" "${and_train[@]}" \
    --margin-m 100 --out "$AND_DATA"
  datasets+=("$AND_DATA")
fi

# 3b. With GAP_SEVERITIES (e.g. "1 2"), the map-side gap augmentation: the Liechtenstein and
#     Andorra worlds again with the gap on the map (`sim world --gap-on-map --gap-severity S`,
#     seeds 11, 12, …: the gap table's maps are seed 1 and the benchmark's square), exported from
#     the same drives with the same exclusions over that raster. training/train.py --gap-data
#     pairs each with its clean dataset ("CLEAN=GAP" lines, printed after the datasets).
gaps=()
k=0
for sev in $GAP_SEVERITIES; do
  k=$((k + 1))
  gw=$OUT/liechtenstein-gap-$sev
  [ -f "$gw/satellite.tif" ] || "$BIN" sim world --osm "$DATA/liechtenstein-2024-03.osm.pbf" --out-dir "$gw" \
    --seed $((10 + k)) --gap-on-map --gap-severity "$sev" >/dev/null
  gd=$OUT/train-data-$NAME-li-gap-$sev
  [ -f "$gd/queries.json" ] || "$BIN" dataset export --raster "$gw/satellite.tif" "${li_train[@]}" \
    --val "$DRIVES/li-dev" "${excl[@]}" --exclude-radius-m 200 --margin-m 100 --out "$gd"
  gaps+=("$LI_DATA=$gd")
  if [ "$AND_DRIVES" -gt 0 ]; then
    gw=$OUT/andorra-gap-$sev
    [ -f "$gw/satellite.tif" ] || "$BIN" sim world --osm "$DATA/andorra-2020.osm.pbf" --out-dir "$gw" \
      --seed $((10 + k)) --bbox "$ANDORRA_BBOX" --gap-on-map --gap-severity "$sev" >/dev/null
    gd=$OUT/train-data-$NAME-andorra-gap-$sev
    [ -f "$gd/queries.json" ] || "$BIN" dataset export --raster "$gw/satellite.tif" "${and_train[@]}" \
      --margin-m 100 --out "$gd"
    gaps+=("$AND_DATA=$gd")
  fi
done
if [ "${1:-}" = "--data-only" ]; then printf '%s\n' "${datasets[@]}" "${gaps[@]}"; exit 0; fi

# 4. Train, export, quantise.
gap_args=()
if [ "${#gaps[@]}" -gt 0 ]; then gap_args=(--gap-data "${gaps[@]}"); fi
train_and_export "$NAME" "$RUN" "$LI_DATA" --data "${datasets[@]}" "${gap_args[@]}" --drop-buildings-p 0.15
PYTHONPATH=.deps/python python3 training/quantize.py --model "models/$NAME.onnx" --data "$LI_DATA" \
  --out "models/$NAME-int8.onnx"
(cd models && sha256sum "$NAME-int8.onnx" > "$NAME-int8.onnx.sha256")
echo "exported models/$NAME.onnx and models/$NAME-int8.onnx"
