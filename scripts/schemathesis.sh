#!/usr/bin/env bash
# Property-based API tests: Schemathesis (pinned, from PyPI, into .deps/schemathesis) generates
# requests from the committed openapi/openapi.yaml and sends them to a real `l2rsi serve` (a
# SQLite file, a small generated city imported as map `city`, an all-scope key). It fails on any
# 5xx, any crash (no answer) and any answer whose body or content type does not match the
# document. Operations that would end the run's own footing are left out: revoking keys (it
# could revoke its own) and deleting maps.
#
# Usage: scripts/schemathesis.sh [MAX_EXAMPLES_PER_OPERATION]   (default 40; CI uses the default)
# L2RSI_BIN picks the binary (default target/debug/l2rsi, which `cargo test` builds); L2RSI_ST_SEED
# the generator's seed (default 1, so CI runs are reproducible).
set -euo pipefail
cd "$(dirname "$0")/.."
EXAMPLES="${1:-40}"
BIN="${L2RSI_BIN:-${CARGO_TARGET_DIR:-target}/debug/l2rsi}"
ST_VERSION=4.32.5
VENV=.deps/schemathesis
if [ ! -x "$VENV/bin/st" ] || ! "$VENV/bin/st" --version 2>/dev/null | grep -q "$ST_VERSION"; then
  echo "schemathesis: installing schemathesis==$ST_VERSION into $VENV" >&2
  python3 -m venv "$VENV"
  "$VENV/bin/pip" install --quiet --disable-pip-version-check "schemathesis==$ST_VERSION"
fi
[ -x "$BIN" ] || cargo build --locked --bin l2rsi
WORK="$(mktemp -d)"
SERVER_PID=""
cleanup() {
  [ -n "$SERVER_PID" ] && kill "$SERVER_PID" 2>/dev/null || true
  rm -rf "$WORK"
}
trap cleanup EXIT
cat >"$WORK/config.toml" <<EOF
[server]
bind = "127.0.0.1:0"
[database]
url = "sqlite://$WORK/l2rsi.db"
[encoder]
model = "models/baseline-pyramid-pool-v2.onnx"
[index]
cache_dir = "$WORK/index"
[auth]
requests_per_s = 0
EOF
L2="$BIN --config $WORK/config.toml"
export L2RSI_LOG=warn
$L2 bench synthetic-map --width-m 600 --height-m 600 --seed 4 --out "$WORK/city.tif" >/dev/null
$L2 map import "$WORK/city.tif" --name city >/dev/null
KEY="$($L2 key create --name schemathesis --scope admin,query,read)"
$L2 serve --addr-file "$WORK/addr" 2>"$WORK/server.log" &
SERVER_PID=$!
for _ in $(seq 600); do [ -s "$WORK/addr" ] && break; sleep 0.1; done
[ -s "$WORK/addr" ] || { cat "$WORK/server.log" >&2; echo "schemathesis: the server did not start" >&2; exit 1; }
ADDR="$(cat "$WORK/addr")"
echo "schemathesis: $EXAMPLES examples per operation against http://$ADDR" >&2
status=0
# One worker: with two, Hypothesis' concurrent ast.parse of lambda sources trips a CPython 3.11
# bug ("SystemError: AST constructor recursion depth mismatch") and the run errors out.
NO_COLOR=1 "$VENV/bin/st" run openapi/openapi.yaml \
  --url "http://$ADDR" \
  -H "Authorization: Bearer $KEY" \
  --checks not_a_server_error,status_code_conformance,response_schema_conformance,content_type_conformance,response_headers_conformance \
  --max-examples "$EXAMPLES" \
  --exclude-operation-id revokeKey --exclude-operation-id deleteMap \
  --request-timeout 60 \
  --workers 1 \
  --seed "${L2RSI_ST_SEED:-1}" \
  --generation-database none || status=$?
if ! kill -0 "$SERVER_PID" 2>/dev/null; then
  echo "schemathesis: the server died during the run" >&2
  tail -50 "$WORK/server.log" >&2
  exit 1
fi
if grep -q "panicked" "$WORK/server.log"; then
  echo "schemathesis: a handler panicked (answered 500):" >&2
  grep -m5 "panicked" "$WORK/server.log" >&2
  status=1
fi
exit "$status"
