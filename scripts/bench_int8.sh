#!/usr/bin/env bash
# The int8 encoder against its fp32 source on the accuracy benchmark's test drive (databases S
# and G, seed 1, as scripts/bench_accuracy.sh), and how models/l2rsi-cnn-v2-int8.onnx was made:
#   1. the benchmark's Liechtenstein world, test drive and training drive 1 (seed 111),
#   2. `l2rsi dataset export` of training drive 1 (away from the test drive) as calibration data,
#   3. training/quantize.py (static QDQ int8, calibrated on 512 BEVs + 512 submaps),
#   4. map import S and G and `l2rsi eval` for both models.
# Writes var/bench/int8/report-<model>-<db>.md. QUANTIZE=0 evaluates the committed int8 model
# without re-making it. Takes about 10 minutes on 2 cores.
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/shared_dir.sh
scripts/setup.sh
cargo build --release --locked
BIN=target/release/l2rsi
. scripts/bench_lib.sh
OUT=var/bench
LI=$OUT/liechtenstein
W=$OUT/int8
export L2RSI_LOG__LEVEL=warn
mkdir -p "$W" "$OUT/drives"
[ -f "$LI/satellite.tif" ] || "$BIN" sim world --osm "${L2RSI_SHARED_DIR:-../shared}/data/osm/liechtenstein-2024-03.osm.pbf" --out-dir "$LI" --seed 1
[ -f "$OUT/drives/li-test/drive.json" ] || "$BIN" sim drive --world "$LI/world_drive.json" --out-dir "$OUT/drives/li-test" \
  --length-m 5000 --seed 101 --bbox-utm "$(box 800)" --raster "$LI/satellite.tif" --side-by-side 6
if [ "${QUANTIZE:-1}" = 1 ]; then
  [ -f "$OUT/drives/li-dev/drive.json" ] || "$BIN" sim drive --world "$LI/world_drive.json" --out-dir "$OUT/drives/li-dev" \
    --length-m 2000 --seed 102 --bbox-utm "$DEV_BOX" --exclude-near "$OUT/drives/li-test"
  [ -f "$OUT/drives/li-train-1/drive.json" ] || "$BIN" sim drive --world "$LI/world_drive.json" --out-dir "$OUT/drives/li-train-1" \
    --length-m 10000 --seed 111 --exclude-near "$OUT/drives/li-test" "$OUT/drives/li-dev"
  "$BIN" dataset export --raster "$LI/satellite.tif" --train "$OUT/drives/li-train-1" \
    --exclude-near "$OUT/drives/li-test" --out "$W/calib" >/dev/null
  PYTHONPATH=.deps/python python3 training/quantize.py --model models/l2rsi-cnn-v2.onnx --data "$W/calib" \
    --out models/l2rsi-cnn-v2-int8.onnx
  (cd models && sha256sum l2rsi-cnn-v2-int8.onnx > l2rsi-cnn-v2-int8.onnx.sha256)
fi
for m in l2rsi-cnn-v2 l2rsi-cnn-v2-int8; do
  export L2RSI_ENCODER__MODEL=models/$m.onnx L2RSI_DATABASE__URL=sqlite://$W/$m.db L2RSI_INDEX__CACHE_DIR=$W/index-$m
  "$BIN" map import "$LI/satellite.tif" --name li-S --replace --crop-utm "$(box 1000)" >/dev/null
  "$BIN" map import "$LI/satellite.tif" --name li-G --replace >/dev/null
  for db in S G; do
    "$BIN" eval --drive "$OUT/drives/li-test" --map "li-$db" --out-dir "$W/report-$m/li-$db" --seed 1 > "$W/report-$m-$db.md"
    echo "== $m, database $db"
    grep -A5 "^| refiner | R@1" "$W/report-$m-$db.md"
  done
done
"$BIN" bench encoder --model models/l2rsi-cnn-v2.onnx --model models/l2rsi-cnn-v2-int8.onnx
