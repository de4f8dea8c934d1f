# Sourced by the scripts: exports L2RSI_SHARED_DIR, the shared data folder (OpenStreetMap
# extracts, the SemanticKITTI scan) that lives outside the repository. Unless it is set: the
# `shared` folder beside this repository, else the one beside the repository this clone was made
# from (a clone in a temporary folder), else it stays unset and the tests that need it say so.
if [ -z "${L2RSI_SHARED_DIR:-}" ]; then
  if [ -d ../shared/data ]; then
    L2RSI_SHARED_DIR=$(cd ../shared && pwd)
  else
    _origin=$(git config --get remote.origin.url 2>/dev/null || true)
    _origin=${_origin#file://}
    if [ -n "$_origin" ] && [ -d "$_origin/../shared/data" ]; then
      L2RSI_SHARED_DIR=$(cd "$_origin/../shared" && pwd)
    fi
    unset _origin
  fi
fi
if [ -n "${L2RSI_SHARED_DIR:-}" ]; then
  export L2RSI_SHARED_DIR
fi
