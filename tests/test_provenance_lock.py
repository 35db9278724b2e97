"""The dependency digest is the lock files' digest, computed the same way in Python and in setup."""

import subprocess
import sys
from pathlib import Path

from ilgate import provenance

REPO = Path(__file__).resolve().parents[1]


def test_lock_files_digest_matches_the_setup_script_definition():
    listing = subprocess.run(["sha256sum", *provenance.LOCK_FILES], cwd=REPO, capture_output=True,
                             check=True).stdout
    expected = subprocess.run(["sha256sum"], input=listing, capture_output=True, check=True).stdout.split()[0]
    assert provenance.lock_files_digest(REPO) == expected.decode()


def test_lock_digest_is_what_setup_installed_or_the_checkout_lock():
    stamp = Path(sys.prefix) / provenance.LOCK_STAMP
    want = stamp.read_text().strip() if stamp.is_file() else provenance.lock_files_digest(REPO)
    assert provenance.lock_digest() == want
    assert len(want) == 64 and int(want, 16) >= 0
