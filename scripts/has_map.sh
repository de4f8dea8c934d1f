# Sourced by the accuracy bench scripts (needs BIN): whether the configured database holds map $1.
# Not `map list | grep -q`: under pipefail grep's early exit fails the pipeline, so that check
# never matched and every call re-imported.
has_map() { "$BIN" map list 2>/dev/null | awk -v m="$1" '$1 == m { found = 1 } END { exit !found }'; }
