#!/usr/bin/env bash
# Creates .venv with the pinned two-step install; a no-op when it is already there.
#
# The heavy environment (torch, lerobot, mujoco, robosuite: ~6 GB) is keyed on the hash of
# the pinned requirement files and kept under ~/.cache/ilgate, so a fresh clone (CI clones
# main into a new folder every run) reuses it instead of reinstalling; .venv is a symlink.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3.12}
hash=$(cat requirements/base.txt requirements/nodeps.txt | sha256sum | cut -c1-16)
cache=${ILGATE_VENV_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/ilgate}
target="$cache/venv-$hash"

if [ ! -f "$target/.complete" ]; then
  echo "setup: creating $target (pinned two-step install, a few minutes)"
  rm -rf "$target"   # a half-built environment (no .complete marker) is rebuilt
  mkdir -p "$cache"
  "$PY" -m venv "$target"
  "$target/bin/pip" install -q --upgrade pip
  "$target/bin/pip" install -q -r requirements/base.txt
  "$target/bin/pip" install -q --no-deps -r requirements/nodeps.txt
  touch "$target/.complete"
fi

if [ -L .venv ] || [ ! -e .venv ]; then
  ln -sfn "$target" .venv
fi
# The project itself is installed editable from this clone; redo it when .venv points elsewhere.
here=$(pwd -P)
if ! .venv/bin/python -c "import ilgate, sys; sys.exit(0 if ilgate.__file__.startswith('$here/') else 1)" 2>/dev/null; then
  .venv/bin/pip install -q --no-deps --no-build-isolation -e . >/dev/null
fi
