#!/usr/bin/env bash
# make setup: this clone's own .venv from the hash-locked requirements; a no-op when it is current.
#
# - requirements/lock.txt (step 1) and requirements/nodeps.lock.txt (step 2: robosuite and mink,
#   installed without their declared dependencies) pin every distribution with its hashes. `make lock`
#   writes them from pyproject.toml, requirements/*.in and requirements/constraints.txt; a lock whose
#   first line does not match those inputs is refused here.
# - .venv is a real virtual environment inside this clone, with ilgate installed editable from this
#   clone's src/. Distributions come from uv's cache (~/.cache/uv, or UV_CACHE_DIR), hard-linked when
#   on the same filesystem, so another clone (CI's fresh one) costs seconds and little disk; no two
#   clones share an environment.
# - .venv/.ilgate-setup records the lock digest, the interpreter and the clone's path: when they
#   match, setup does nothing. Otherwise a fresh environment is built beside it (.venv.building) and
#   swapped in, so a test already running on the old one is not disturbed by a half-done install.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3.12}
source tools/uv.sh

# 1. The lock must be current with its inputs.
inputs=$("$PY" tools/lock_inputs.py)
for f in requirements/lock.txt requirements/nodeps.lock.txt requirements/tools.txt; do
  if [ "$(sed -n '1s/^# inputs-sha256: \([0-9a-f]*\).*/\1/p' "$f" 2>/dev/null)" != "$inputs" ]; then
    echo "setup: $f is out of date with pyproject.toml / requirements/*.in; refresh it with: make lock" >&2
    exit 1
  fi
done

# 2. Nothing to do when .venv was built from these lock files, by this interpreter, for this clone.
lock_digest=$(sha256sum requirements/lock.txt requirements/nodeps.lock.txt | sha256sum | cut -d' ' -f1)
python=$("$PY" -c 'import sys; print(sys.executable)')
stamp="lock=$lock_digest python=$python $("$PY" -V) clone=$(pwd -P)"
# Camera rendering (collect --cameras, the gates of camera checkpoints, their tests) needs an EGL or
# OSMesa library from the system, which pip cannot install: say so in one line, and go on.
"$python" -c "import ctypes.util as u, sys; sys.exit(not (u.find_library('EGL') or u.find_library('OSMesa')))" \
  || echo "setup: warning: no libEGL or libOSMesa: camera rendering needs Mesa (Debian: apt-get install -y libegl1 libgl1-mesa-dri)" >&2
current() { [ ! -L .venv ] && [ "$(cat .venv/.ilgate-setup 2>/dev/null)" = "$stamp" ]; }
current && exit 0

exec 9>.venv-setup.lock   # one setup at a time per clone (two `make test` started together)
flock 9
current && exit 0

# 3. Build the environment beside the old one.
ensure_uv
echo "setup: building .venv from requirements/lock.txt + nodeps.lock.txt (seconds from a warm uv cache, minutes cold)"
rm -rf .venv.building   # left over from an interrupted setup
"$UV" venv --quiet --relocatable --python "$python" .venv.building
# Step 1 and step 2 in one exact sync: sync installs exactly the listed distributions and resolves
# nothing, so robosuite and mink go in without their declared dependencies (mink's numpy<2).
"$UV" pip sync --quiet --python .venv.building/bin/python --require-hashes \
  requirements/lock.txt requirements/nodeps.lock.txt
"$UV" pip install --quiet --python .venv.building/bin/python --no-deps --no-build-isolation -e .
echo "$lock_digest" > .venv.building/ilgate-lock.sha256   # what provenance reads as the dependency digest
echo "$stamp" > .venv.building/.ilgate-setup

# 4. Swap it in. An old-style .venv (a symlink to a venv shared under ~/.cache/ilgate) loses only
#    the link: its target may be another clone's environment.
if [ -L .venv ]; then
  rm -f .venv
elif [ -e .venv ]; then
  rm -rf .venv.old
  mv -T .venv .venv.old
fi
mv -T .venv.building .venv
rm -rf .venv.old
here=$(pwd -P)
.venv/bin/python -c "import ilgate, sys; sys.exit(ilgate.__file__.startswith('$here/src/') is False)" \
  || { echo "setup: .venv's ilgate does not import from $here/src" >&2; exit 1; }
echo "setup: .venv is current (lock $lock_digest)"
