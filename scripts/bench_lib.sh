# Sourced by the bench and training scripts: what they share (one definition each, so a change
# lands in all).

# Vaduz (Liechtenstein) centre, UTM 32N: the test routes stay within ±800 m of it, the maps S, M
# and L are squares of 2, 3 and 4 km around it, li-tiny and li-small ±90 m and ±250 m.
VADUZ_E=539500
VADUZ_N=5221000

# `box H`: the square of half-size H metres around the Vaduz centre, as `--bbox-utm` and
# `--crop-utm` take it (min_e,min_n,max_e,max_n).
box() { echo "$((VADUZ_E - $1)),$((VADUZ_N - $1)),$((VADUZ_E + $1)),$((VADUZ_N + $1))"; }

# The development drive (ablations, quantisation) is in Schaan, 2.6 km north, apart from the
# test routes; the map li-dev is this square.
DEV_BOX=537950,5222930,539350,5224330

# The Andorra world of the benchmark and of training: the valley from Sant Julià de Lòria to
# Encamp (Andorra la Vella and Escaldes, villages, mountain roads and forest), about 9 × 11 km.
ANDORRA_BBOX=1.47,42.45,1.58,42.55

# The held-back rural test (the rural test of models trained on Andorra): Liechtenstein's south,
# 12 × 7.5 km of Triesen, Balzers, the south of Triesenberg, the mountain villages of Steg and
# Malbun, forest and alpine roads, from 1 km south of the L map. No training drive of v3 went
# there (its three Liechtenstein drives circle the Unterland, north of 5,228 km), and with
# train_robust.sh HOLD_BACK=1 no query or map submap within 200 m of it is ever exported.
LI_SOUTH_BOX=535500,5210500,547500,5218000

# `model_name [MODEL]`: the file stem of MODEL, else of $L2RSI_ENCODER__MODEL, else of the model
# that config.toml names (reports and databases are kept per model).
model_name() {
  basename "${1:-${L2RSI_ENCODER__MODEL:-$(sed -n 's/^model *= *"\(.*\)"/\1/p' config.toml | head -1)}}" .onnx
}

# `require_bin SCRIPT`: stops SCRIPT unless $BIN is an executable (scripts that take L2RSI_BIN do
# not build, so that an hour-long run survives a rebuild).
require_bin() { [ -x "$BIN" ] || { echo "$1: $BIN is missing (cargo build --release)" >&2; exit 1; }; }

# `has_map NAME` (needs BIN): whether the configured database holds map NAME.
# Not `map list | grep -q`: under pipefail grep's early exit fails the pipeline, so that check
# never matched and every call re-imported.
has_map() { "$BIN" map list 2>/dev/null | awk -v m="$1" '$1 == m { found = 1 } END { exit !found }'; }

# `train_and_export NAME RUN EXPORT_DATA TRAIN_ARGS…`: installs the training environment, trains
# into RUN (resuming from RUN/last.pt when it is there; EPOCHS, DEVICE and $TRAIN_ARGS apply) and
# exports RUN/best.pt as models/NAME.onnx, its metadata read from EXPORT_DATA.
train_and_export() {
  local name=$1 run=$2 export_data=$3
  shift 3
  bash training/setup.sh
  local py=.deps/train-venv/bin/python resume=()
  mkdir -p "$run"
  if [ -f "$run/last.pt" ]; then resume=(--resume); fi
  # shellcheck disable=SC2086
  "$py" training/train.py --out "$run" --epochs "${EPOCHS:-12}" --device "${DEVICE:-cpu}" "$@" "${resume[@]}" \
    ${TRAIN_ARGS:-} | tee -a "$run/train.log"
  "$py" training/export.py --checkpoint "$run/best.pt" --out "models/$name.onnx" --data "$export_data"
}

# `cpu_line` (needs BIN): the CPU a benchmark's figures come from (`l2rsi bench cpu`: model name,
# family and model, vector extensions, logical CPUs). The benchmarks print it first: machines
# differ by up to 4× per BEV, so a figure is only comparable with others from the same CPU.
cpu_line() { "$BIN" bench cpu; }
