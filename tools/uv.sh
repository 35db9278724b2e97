# Sourced by tools/setup_venv.sh and tools/lock.sh: `ensure_uv` sets UV to the uv release that
# requirements/tools.txt pins, installed once (pip, hash-checked) into a tools folder outside any
# project venv: ~/.cache/ilgate/tools/uv-<hash of tools.txt>/ (ILGATE_TOOLS moves it).
ensure_uv() {
  local tools=${ILGATE_TOOLS:-${XDG_CACHE_HOME:-$HOME/.cache}/ilgate/tools}
  local h dir tmp
  h=$(grep -v '^#' requirements/tools.txt | sha256sum | cut -c1-16)  # the pin and its hashes, not the header
  dir="$tools/uv-$h"
  if [ ! -x "$dir/bin/uv" ]; then
    mkdir -p "$tools"
    tmp=$(mktemp -d "$tools/.uv-$h.XXXXXX")
    "$PY" -m pip install -qq --disable-pip-version-check --no-deps --require-hashes --only-binary :all: \
      --target "$tmp" -r requirements/tools.txt
    # Another clone's setup may have installed it meanwhile: keep theirs.
    mv -T "$tmp" "$dir" 2>/dev/null || rm -rf "$tmp"
  fi
  UV="$dir/bin/uv"
}
