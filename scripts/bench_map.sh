# Sourced by scripts/bench_server.sh and scripts/bench_scaleout.sh: a fresh PostgreSQL database
# $DB on $PG (with DATABASE=sqlite: a fresh SQLite file $W/$DB.sqlite instead), the service's environment for it (index cache under $W, no rate limit, quiet
# logs), the generated 2 km city (or $MAP_TIF) imported as map `bench`, and a query key.
# Needs BIN, PG, W, DB; sets TIF and KEY. Settings given as KEY=VALUE arguments are exported
# before the import, so the map is embedded by the model the servers will run.
bench_map() {
  mkdir -p "$W"
  if [ "${DATABASE:-postgres}" = sqlite ]; then
    rm -f "$W/$DB.sqlite" "$W/$DB.sqlite-wal" "$W/$DB.sqlite-shm"
    export L2RSI_DATABASE__URL="sqlite://$W/$DB.sqlite"
  else
    psql -q "$PG/postgres" -c "DROP DATABASE IF EXISTS $DB" -c "CREATE DATABASE $DB" >/dev/null
    export L2RSI_DATABASE__URL="$PG/$DB"
  fi
  export L2RSI_INDEX__CACHE_DIR="$W/index"
  export L2RSI_AUTH__REQUESTS_PER_S=0
  export L2RSI_LOG=warn
  local kv
  for kv in "$@"; do export "${kv?}"; done
  TIF=${MAP_TIF:-$W/map.tif}
  [ -f "$TIF" ] || "$BIN" bench synthetic-map --width-m 2000 --height-m 2000 --out "$TIF" >/dev/null
  "$BIN" map import "$TIF" --name bench --replace >/dev/null
  KEY=$("$BIN" key create --name "bench-$DB" --scope query)
}
