#!/usr/bin/env bash
# The gap table (issue 17): Recall@1 per refiner against the severity of the temporal gap
# between the map and the drive. One Liechtenstein world (6 × 6 km around Vaduz) per severity
# with the whole gap on the map side (`sim world --gap-on-map --gap-severity S`: buildings and
# trees removed and added, road ways built, removed and re-aligned), so one set of drives (the
# extract as it is) serves every map. Severity 1 is two real OpenStreetMap snapshots three
# years apart (5 % of buildings and 15 % of road ways differ), 0 is none. Each map is the
# benchmark's S square (2 × 2 km, 3,273 submaps); SEEDS route drives of 5 km each
# (`--route shortest-paths`, as scripts/bench_seeds.sh) are evaluated on every map.
# Which ways and buildings change is itself a draw: one route that starts on a way the map
# lacks moves a row by points. So every severity above 0 is drawn GAP_SEEDS times
# (`sim world --gap-seed G`, the world itself the same), and each row is the mean over the
# drive seeds times the gap seeds (reports gap-S/seed-N for gap seed 1, gap-S/gN-seed-N else;
# REPORT/draws.md has a row per draw).
# Env: SEVERITIES ("0 0.5 1 2"), SEEDS ("1 2 3 4"), GAP_SEEDS ("1 2 3 4"), OUT (var/bench),
# REPORT, plus L2RSI_*.
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/shared_dir.sh
cargo build --release --locked
BIN=target/release/l2rsi
. scripts/bench_lib.sh
OUT=${OUT:-var/bench}
G=$OUT/gap
SEVERITIES=${SEVERITIES:-0 0.5 1 2}
SEEDS=${SEEDS:-1 2 3 4}
GAP_SEEDS=${GAP_SEEDS:-1 2 3 4}
MODEL_NAME=$(model_name)
REPORT=${REPORT:-$G/report-$MODEL_NAME}
export L2RSI_DATABASE__URL=${L2RSI_DATABASE__URL:-sqlite://$G/$MODEL_NAME.db}
export L2RSI_INDEX__CACHE_DIR=${L2RSI_INDEX__CACHE_DIR:-$G/index-$MODEL_NAME}
export L2RSI_LOG__LEVEL=${L2RSI_LOG__LEVEL:-warn}
mkdir -p "$G" "$REPORT"
# The realisations: "SEVERITY GAP_SEED" lines; gap seed 1 is the only one at severity 0 (no gap
# to draw).
realisations() {
  for sev in $SEVERITIES; do
    for g in $GAP_SEEDS; do
      if [ "$g" = 1 ] || awk "BEGIN{exit !($sev > 0)}"; then echo "$sev $g"; fi
    done
  done
}
# A draw's name in its world, map and report folders: none for draw 1 (the names it had before
# there were others), gK for draw K.
draw_name() { [ "$1" = 1 ] || echo "g$1"; }
suffix() { local d; d=$(draw_name "$1"); echo "${d:+-$d}"; }
# The reports of severity $1, draw $2, less the drive seed: PREFIX-N is drive seed N's folder.
reports_of() { local d; d=$(draw_name "$2"); echo "$REPORT/gap-$1/${d:+$d-}seed"; }
while read -r sev g; do
  w=$G/severity-$sev$(suffix "$g")
  [ -f "$w/satellite.tif" ] || "$BIN" sim world --osm "${L2RSI_SHARED_DIR:-../shared}/data/osm/liechtenstein-2024-03.osm.pbf" \
    --out-dir "$w" --seed 1 --gap-seed "$g" --bbox-utm "$(box 3000)" --epsg 32632 --gap-on-map --gap-severity "$sev" </dev/null >/dev/null
  has_map "gap-$sev$(suffix "$g")" \
    || "$BIN" map import "$w/satellite.tif" --name "gap-$sev$(suffix "$g")" --replace --crop-utm "$(box 1000)" </dev/null >/dev/null
done < <(realisations)
first=$(echo "$SEVERITIES" | awk '{print $1}')
for s in $SEEDS; do
  d=$G/drives/route-$s
  [ -f "$d/drive.json" ] || "$BIN" sim drive --world "$G/severity-$first/world_drive.json" --out-dir "$d" \
    --length-m 5000 --seed $((s * 100 + 1)) --bbox-utm "$(box 800)" --route shortest-paths >/dev/null
  while read -r sev g; do
    "$BIN" eval --drive "$d" --map "gap-$sev$(suffix "$g")" --out-dir "$(reports_of "$sev" "$g")-$s" --seed "$s" \
      </dev/null >/dev/null
  done < <(realisations)
done
args=()
for sev in $SEVERITIES; do args+=("gap-$sev=$REPORT/gap-$sev"); done
python3 scripts/summarize_seeds.py "${args[@]}" | tee "$REPORT/summary.md"
# The same per draw of the gap, to show how far one draw moves a row.
draws=()
while read -r sev g; do draws+=("gap-$sev-g$g=$(reports_of "$sev" "$g")-*"); done < <(realisations)
python3 scripts/summarize_seeds.py "${draws[@]}" > "$REPORT/draws.md"
