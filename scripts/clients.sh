#!/usr/bin/env bash
# Generated clients end to end, from the committed openapi/openapi.yaml:
#   1. openapi-spec-validator on the document;
#   2. a Python client (openapi-python-client, pinned, into .deps/clients-venv) and
#      clients/python/integration.py, which drives a real `l2rsi serve` through it only: maps,
#      localisation (JSON and multipart BEV, KITTI and PCD clouds), BEV rendering, an STPE
#      session along a simulated drive (JSON and multipart batches, GeoJSON answers, track,
#      density PNG) and keys;
#   3. a TypeScript client (@hey-api/openapi-ts and typescript, pinned in clients/ts, installed
#      into .deps/clients-ts by npm ci) and `tsc --noEmit` on clients/ts/check.ts.
# The generators read one media type per request body or answer, so each client is also
# generated from a variant of the document with the second media types (clients/variant.py).
# Generated code goes to target/clients (never committed). Installs what is missing; idempotent.
#
# Usage: scripts/clients.sh   L2RSI_BIN picks the binary (default target/debug/l2rsi).
set -euo pipefail
cd "$(dirname "$0")/.."
BIN="${L2RSI_BIN:-${CARGO_TARGET_DIR:-target}/debug/l2rsi}"
PY_GEN_VERSION=0.29.1
VALIDATOR_VERSION=0.9.0
VENV=.deps/clients-venv
TS_DEPS=.deps/clients-ts
OUT=target/clients
DOC=openapi/openapi.yaml
say() { echo "clients: $*"; }
SECONDS=0

# --- installs ---------------------------------------------------------------------------------
if [ ! -x "$VENV/bin/openapi-python-client" ] \
  || ! "$VENV/bin/openapi-python-client" --version 2>/dev/null | grep -q "version: $PY_GEN_VERSION\$"; then
  say "installing openapi-python-client==$PY_GEN_VERSION into $VENV" >&2
  python3 -m venv "$VENV"
  "$VENV/bin/pip" install --quiet --disable-pip-version-check "openapi-python-client==$PY_GEN_VERSION"
fi
VALIDATOR="$(command -v openapi-spec-validator || true)"
if [ -z "$VALIDATOR" ]; then
  VALIDATOR="$VENV/bin/openapi-spec-validator"
  if [ ! -x "$VALIDATOR" ]; then
    say "installing openapi-spec-validator==$VALIDATOR_VERSION into $VENV" >&2
    "$VENV/bin/pip" install --quiet --disable-pip-version-check "openapi-spec-validator==$VALIDATOR_VERSION"
  fi
fi
if [ ! -x "$TS_DEPS/node_modules/.bin/openapi-ts" ] || ! cmp -s clients/ts/package-lock.json "$TS_DEPS/package-lock.json"; then
  say "installing clients/ts/package-lock.json into $TS_DEPS (npm ci)" >&2
  mkdir -p "$TS_DEPS"
  cp clients/ts/package.json clients/ts/package-lock.json "$TS_DEPS/"
  (cd "$TS_DEPS" && npm ci --no-audit --no-fund --loglevel=error >/dev/null)
fi
[ -x "$BIN" ] || cargo build --locked --bin l2rsi

# --- 1. the document --------------------------------------------------------------------------
"$VALIDATOR" "$DOC" | sed 's/^/clients: /'

# --- 2. generation ----------------------------------------------------------------------------
rm -rf "$OUT"
mkdir -p "$OUT/python" "$OUT/ts"
"$VENV/bin/python" clients/variant.py "$DOC" "$OUT/openapi-variant.json" | sed 's/^/clients: /'
# Operations the integration and check.ts use: a generator warning that names one fails the run.
NEEDED='GET /v1/version|GET /v1/maps|POST /v1/maps|GET /v1/jobs|GET /v1/jobs/\{id\}|POST /v1/maps/\{map\}/localize|POST /v1/bev|POST /v1/sessions|GET /v1/sessions/\{id\}|DELETE /v1/sessions/\{id\}|POST /v1/sessions/\{id\}/queries|GET /v1/sessions/\{id\}/density|GET /v1/keys|POST /v1/keys|DELETE /v1/keys/\{id\}'
py_generate() { # DOCUMENT PACKAGE
  local log="$OUT/python/$2.log"
  # ruff (a dependency of the generator) formats the generated code: it must be on PATH.
  PATH="$PWD/$VENV/bin:$PATH" "$VENV/bin/openapi-python-client" generate --path "$1" \
    --output-path "$OUT/python/$2" --meta none --config clients/python/openapi-python-client.yaml >"$log" 2>&1 \
    || { cat "$log" >&2; say "openapi-python-client failed on $1" >&2; exit 1; }
  # A post hook that did not run leaves a workaround out (clients/python/openapi-python-client.yaml).
  if grep -Eq "Skipping Integration|^(sed|ruff) failed" "$log"; then
    cat "$log" >&2
    say "an openapi-python-client post hook did not run (above)" >&2
    exit 1
  fi
  if grep -Eq "WARNING parsing ($NEEDED) within" "$log"; then
    cat "$log" >&2
    say "openapi-python-client left out (part of) an operation the integration needs (above)" >&2
    exit 1
  fi
  if grep -q "Warning" "$log"; then
    say "note: openapi-python-client warnings on $1 (no operation the integration uses):"
    grep -E "^WARNING" "$log" | sed 's/^/clients:   /'
  fi
  say "python client $2 generated from $1 ($(find "$OUT/python/$2/api" -name '*.py' ! -name '__init__.py' | wc -l) operations)"
}
py_generate "$DOC" l2rsi_client
py_generate "$OUT/openapi-variant.json" l2rsi_client_alt
# (./ : a bare relative path with a slash reads as a Hey API registry name "org/project".)
"$TS_DEPS/node_modules/.bin/openapi-ts" -i "./$DOC" "./$OUT/openapi-variant.json" \
  -o "$OUT/ts/main" "$OUT/ts/variant" -c @hey-api/client-fetch --no-log-file --silent
"$TS_DEPS/node_modules/.bin/tsc" -p clients/ts/tsconfig.json
say "typescript client generated ($(grep -c '^export const' "$OUT/ts/main/sdk.gen.ts") operations); tsc --noEmit clients/ts/check.ts: ok"

# --- 3. a server with a map, a simulated drive ------------------------------------------------
WORK="$(mktemp -d)"
SERVER_PID=""
cleanup() {
  [ -n "$SERVER_PID" ] && kill "$SERVER_PID" 2>/dev/null || true
  rm -rf "$WORK"
}
trap cleanup EXIT
# The shipped trained encoder (not the baseline Schemathesis uses): the log's localisation
# figures then mean something. A town made up as OpenStreetMap XML, its satellite raster
# imported as map `town`, a ray-cast LiDAR drive through it (SemanticKITTI clouds, odometry,
# magnetometer, truth), and a small generated city for the import through the API.
cat >"$WORK/config.toml" <<EOF
[server]
bind = "127.0.0.1:0"
[database]
url = "sqlite://$WORK/l2rsi.db"
[encoder]
model = "models/l2rsi-cnn-v2.onnx"
[index]
cache_dir = "$WORK/index"
[auth]
requests_per_s = 0
EOF
L2="$BIN --config $WORK/config.toml"
export L2RSI_LOG=warn
quiet() { "$@" >"$WORK/cmd.log" 2>&1 || { cat "$WORK/cmd.log" >&2; say "failed: $*" >&2; return 1; }; }
python3 clients/python/town_osm.py "$WORK/town.osm" --seed 7 | sed 's/^/clients: /'
quiet $L2 sim world --osm "$WORK/town.osm" --out-dir "$WORK/world" --preview-px 512
quiet $L2 sim drive --world "$WORK/world/world_drive.json" --out-dir "$WORK/drive" --length-m 205 --seed 3
quiet $L2 map import "$WORK/world/satellite.tif" --name town
quiet $L2 bench synthetic-map --width-m 300 --height-m 300 --seed 4 --out "$WORK/city.tif"
# Heading-up query BEVs at the drive's true poses, for the JSON queries.
mkdir -p "$WORK/bev"
python3 -c '
import json, sys
for q in json.load(open(sys.argv[1]))["queries"][:20]:
    t = q["truth"]
    print(q["seq"], "%r,%r" % (t["x"], t["y"]), t["yaw"])
' "$WORK/drive/drive.json" | while read -r seq at yaw; do
  quiet $L2 bev cut "$WORK/world/satellite.tif" --at="$at" --yaw="$yaw" --out "$WORK/bev/$(printf %06d "$seq").png"
done
# The KITTI cloud of query 20 as a PCD, as the README makes one.
PCD_SOURCE="$(python3 -c 'import json, sys; print(json.load(open(sys.argv[1]))["queries"][20]["cloud"])' "$WORK/drive/drive.json")"
quiet $L2 cloud convert "$WORK/drive/$PCD_SOURCE" --out "$WORK/submap.pcd"
KEY="$($L2 key create --name clients --scope admin,query,read 2>"$WORK/cmd.log")" || { cat "$WORK/cmd.log" >&2; exit 1; }
$L2 serve --addr-file "$WORK/addr" 2>"$WORK/server.log" &
SERVER_PID=$!
for _ in $(seq 600); do [ -s "$WORK/addr" ] && break; sleep 0.1; done
[ -s "$WORK/addr" ] || { cat "$WORK/server.log" >&2; say "the server did not start" >&2; exit 1; }
say "server at http://$(cat "$WORK/addr") with map town; data ready after ${SECONDS}s"

# --- 4. the Python integration through the generated client -----------------------------------
status=0
PYTHONPATH="$OUT/python" "$VENV/bin/python" clients/python/integration.py --url "http://$(cat "$WORK/addr")" \
  --key "$KEY" --map town --drive "$WORK/drive" --bev-dir "$WORK/bev" --work "$WORK" \
  --import-tif "$WORK/city.tif" --pcd "$WORK/submap.pcd" || status=$?
if grep -q "panicked" "$WORK/server.log"; then
  say "a handler panicked:" >&2
  grep -m5 "panicked" "$WORK/server.log" >&2
  status=1
fi
[ "$status" -eq 0 ] || { tail -20 "$WORK/server.log" >&2; say "FAILED" >&2; exit "$status"; }
say "all passed in ${SECONDS}s"
