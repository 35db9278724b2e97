"""Print the digest of everything the lock is resolved from (`make lock` writes it into the lock
files' first line; `make setup` refuses a lock whose line differs).

Of pyproject.toml only the parts that feed the resolution count (requires-python, dependencies,
optional-dependencies), so editing, say, pytest's settings does not stale the lock.
"""

import hashlib
import json
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
INPUT_FILES = ("requirements/base.in", "requirements/nodeps.in", "requirements/constraints.txt",
               "requirements/tools.in")


def inputs_digest() -> str:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    wanted = {key: project.get(key) for key in ("requires-python", "dependencies", "optional-dependencies")}
    h = hashlib.sha256(json.dumps(wanted, sort_keys=True).encode())
    for name in INPUT_FILES:
        h.update(b"\0" + name.encode() + b"\0" + (ROOT / name).read_bytes())
    return h.hexdigest()


if __name__ == "__main__":
    sys.stdout.write(inputs_digest() + "\n")
