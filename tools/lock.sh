#!/usr/bin/env bash
# make lock: resolve the hash-pinned lock files from their inputs (needs the package index).
#
#   pyproject.toml dependencies + its extras + requirements/base.in   -> requirements/lock.txt
#   requirements/nodeps.in (robosuite, mink; installed --no-deps)    -> requirements/nodeps.lock.txt
#   requirements/tools.in (uv itself)                                 -> requirements/tools.txt
#
# Versions stay at requirements/constraints.txt (the working set) and at what the lock already
# holds; the resolution is for CPython 3.12 on x86_64 Linux (glibc 2.36: this machine and CI),
# whichever machine runs it. Each lock file's first line carries the inputs' digest.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3.12}
source tools/uv.sh

inputs=$("$PY" tools/lock_inputs.py)
target=(--python-version 3.12 --python-platform x86_64-manylinux_2_36)
common=(--quiet --generate-hashes --custom-compile-command "make lock" --constraints requirements/constraints.txt)

stamp() {  # prepend the inputs line to a freshly compiled lock file
  { echo "# inputs-sha256: $inputs (make setup checks this line; refresh with: make lock)"; cat "$1"; } > "$1.tmp"
  mv "$1.tmp" "$1"
}

# uv itself first, with whatever uv is at hand, so the new pin is what runs the rest.
ensure_uv
"$UV" pip compile "${common[@]}" --no-deps requirements/tools.in -o requirements/tools.txt
stamp requirements/tools.txt
ensure_uv

"$UV" pip compile "${common[@]}" "${target[@]}" pyproject.toml requirements/base.in --extra ray --extra mlflow --extra wandb \
  --excludes requirements/nodeps.in -o requirements/lock.txt
stamp requirements/lock.txt
"$UV" pip compile "${common[@]}" "${target[@]}" --no-deps requirements/nodeps.in -o requirements/nodeps.lock.txt
stamp requirements/nodeps.lock.txt
echo "lock: wrote requirements/lock.txt, nodeps.lock.txt and tools.txt ($(grep -c '^[a-zA-Z0-9]' requirements/lock.txt) + $(grep -c '^[a-zA-Z0-9]' requirements/nodeps.lock.txt) packages)"
