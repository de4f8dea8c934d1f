#!/usr/bin/env bash
# The benchmark's test drive over several drive seeds: SEEDS (default "1 2 3 4") 5 km drives
# around Vaduz that route between distant points (`--route shortest-paths`, not a random walk),
# each evaluated on the maps MAPS (default "li-S li-G") of the configured database with the
# configured encoder, then mean / min / max per map and refiner (scripts/summarize_seeds.py).
# Needs the Liechtenstein world and the maps of scripts/bench_accuracy.sh (or bench_int8.sh).
# CITIES (e.g. "porto monaco munich", default none) adds the cross-scene cities (and "andorra"
# or "li-south", the rural tests): their world and map are made if missing, and SEEDS 2 km
# routes are driven in each.
# SENSOR (e.g. hdl64e, default os1-64) drives the same routes with another LiDAR preset
# (drives li-test-route-<seed>-<sensor>, report folders <map>-<sensor>). STEPS ("drives eval")
# picks the steps: "drives" alone only simulates (scripts/train_robust.sh keeps away from them).
# Disk: a 5 km route is 2.1 GB of KITTI clouds, a 2 km city route 0.6–0.8 GB (twelve seeds of
# S/G and four cities ≈ 70 GB).
# Env: SEEDS, MAPS, CITIES, SENSOR, STEPS, OUT (var/bench), REPORT (var/bench/seeds/<model>),
#      L2RSI_BIN (target/release/l2rsi: a copy keeps a long run off a rebuild), plus L2RSI_* settings.
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/shared_dir.sh
BIN=${L2RSI_BIN:-target/release/l2rsi}
. scripts/bench_lib.sh
OUT=${OUT:-var/bench}
LI=$OUT/liechtenstein
SEEDS=${SEEDS:-1 2 3 4}
MAPS=${MAPS-li-S li-G}  # MAPS="" runs the cities only
MODEL_NAME=$(model_name)
REPORT=${REPORT:-$OUT/seeds/$MODEL_NAME}
BOX=$(box 800)
SENSOR=${SENSOR:-os1-64}
STEPS=${STEPS:-drives eval}
has() { [[ " $STEPS " == *" $1 "* ]]; }
# Drive and report names carry the sensor unless it is the default.
sfx=""
if [ "$SENSOR" != os1-64 ]; then sfx=-$SENSOR; fi
export L2RSI_LOG__LEVEL=${L2RSI_LOG__LEVEL:-warn}
[ -f "$LI/world_drive.json" ] || { echo "bench_seeds: $LI is missing (scripts/bench_accuracy.sh makes it)" >&2; exit 1; }
for s in $SEEDS; do
  d=$OUT/drives/li-test-route-$s$sfx
  [ -f "$d/drive.json" ] || "$BIN" sim drive --world "$LI/world_drive.json" --out-dir "$d" --length-m 5000 \
    --seed $((s * 100 + 1)) --bbox-utm "$BOX" --route shortest-paths --sensor "$SENSOR" >/dev/null
  if has eval; then
    for m in $MAPS; do
      "$BIN" eval --drive "$d" --map "$m" --out-dir "$REPORT/$m$sfx/seed-$s" --seed "$s" >/dev/null
    done
  fi
done
# andorra is the rural test of the models never trained on it (ANDORRA_BBOX, bench_lib.sh);
# li-south the rural test of those trained on Andorra: the held-back part of Liechtenstein
# (LI_SOUTH_BOX), on the Liechtenstein world, its map that box, its routes inside it.
declare -A OSM=([porto]=porto-2020 [monaco]=monaco-2016 [munich]=munchen-2020 [andorra]=andorra-2020)
declare -A CROP=([andorra]="--bbox $ANDORRA_BBOX")
for city in ${CITIES:-}; do
  world=$OUT/$city import_crop=() route_box=()
  if [ "$city" = li-south ]; then
    world=$LI import_crop=(--crop-utm "$LI_SOUTH_BOX") route_box=(--bbox-utm "$LI_SOUTH_BOX")
  fi
  # shellcheck disable=SC2086
  [ -f "$world/satellite.tif" ] || "$BIN" sim world --osm "${L2RSI_SHARED_DIR:-../shared}/data/osm/${OSM[$city]}.osm.pbf" \
    --out-dir "$world" --seed 1 ${CROP[$city]:-} >/dev/null
  has_map "$city" || "$BIN" map import "$world/satellite.tif" --name "$city" --replace "${import_crop[@]}" >/dev/null
  for s in $SEEDS; do
    d=$OUT/drives/$city-route-$s$sfx
    [ -f "$d/drive.json" ] || "$BIN" sim drive --world "$world/world_drive.json" --out-dir "$d" --length-m 2000 \
      --seed $((s * 100 + 3)) --route shortest-paths --sensor "$SENSOR" "${route_box[@]}" >/dev/null
    if has eval; then
      "$BIN" eval --drive "$d" --map "$city" --out-dir "$REPORT/$city$sfx/seed-$s" --seed "$s" >/dev/null
    fi
  done
done
has eval || exit 0
args=()
for m in $MAPS ${CITIES:-}; do args+=("$m$sfx=$REPORT/$m$sfx"); done
python3 scripts/summarize_seeds.py "${args[@]}" | tee "$REPORT/summary.md"
