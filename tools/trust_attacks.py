"""Issue 19's attack table, re-run: each attack done the way it was found, and the exit codes.

    .venv/bin/python tools/trust_attacks.py            # this tree
    PYTHONPATH=<old tree>/src:<old tree> .venv/bin/python tools/trust_attacks.py   # an older one

Real signed decisions from the scripted gates (tests/gates/fakes), real ledger edits with every
unkeyed digest recomputed and the chain rebuilt, checked with the strictest CI command (`gate check
--trusted-keys --policy --require-baseline --ledger-head`) or `ladder status --trusted-keys`. It
uses only what both the old and the new code have, so the same script gives the "before" column.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.gates.fakes import ladder_text, make_inputs, make_workspace, registry  # noqa: E402
from typer.testing import CliRunner  # noqa: E402

from ilgate.cli import app  # noqa: E402
from ilgate.decision import decision_digest  # noqa: E402
from ilgate.gates import runner  # noqa: E402
from ilgate.hashing import canonical_json, digest_without  # noqa: E402
from ilgate.ledger import GENESIS, Ledger  # noqa: E402
from ilgate.signing import generate_key, load_signing_key, write_trusted_keys  # noqa: E402

cli = CliRunner()


def decide(ws, key, candidate, baseline=False, stage="bc", **kw):
    reg = registry()
    inputs = make_inputs(ws, ladder_text(), reg, candidate_id=candidate, baseline=baseline, stage=stage)
    return runner.run_gates(inputs, registry=reg, signing_key=key, **kw)


def rewrite_ledger(ws, edit) -> None:
    out, prev = [], GENESIS
    for line in ws.ledger.read_text().splitlines():
        entry = {k: v for k, v in json.loads(line).items() if k != "digest"}
        edit(entry["seq"], entry)
        entry["prev"] = prev
        prev = digest_without(entry)
        out.append(canonical_json({**entry, "digest": prev}).decode())
    ws.ledger.write_text("\n".join(out) + "\n")


def redigest(path, edit) -> dict:
    d = json.loads(path.read_text())
    edit(d)
    d["digest"] = decision_digest(d)
    path.write_text(json.dumps(d))
    return d


def world(tmp: Path):
    ws = make_workspace(tmp / "ws")
    os.chdir(ws.root)
    pub = generate_key(tmp / "keys" / "ci.pem")
    key = load_signing_key(tmp / "keys" / "ci.pem")
    write_trusted_keys(tmp / "trusted.json", [pub])
    (tmp / "ladder.toml").write_text(ladder_text())
    c1 = decide(ws, key, "ckpt-00000000000000c1", baseline=True, stage="bc")
    c2 = decide(ws, key, "ckpt-00000000000000c2", baseline=True, stage="chunked")
    head = Ledger(ws.ledger).head()
    c3 = decide(ws, key, "ckpt-00000000000000c3", stage="act")  # a signed first approval
    return ws, key, [c1, c2, c3], head


def strict(tmp, head, path):
    return cli.invoke(
        app,
        [
            "gate",
            "check",
            str(path),
            "--trusted-keys",
            str(tmp / "trusted.json"),
            "--policy",
            str(tmp / "ladder.toml"),
            "--require-baseline",
            "--ledger-head",
            head,
        ],
    )


def status(tmp):
    return cli.invoke(app, ["ladder", "status", "--trusted-keys", str(tmp / "trusted.json")])


def downgrade(tmp):
    ws, _, runs, head = world(tmp)
    newest = runs[2].decision_path

    def edit(d):
        d.update(format="ilgate.decision/1", first_approval=False, baseline_id="ckpt-00000000000000c2",
                 summary="promote — every gate passed against ckpt-00000000000000c2")
    forged = redigest(newest, edit)

    def relabel(seq, e):
        if seq == 2:
            e.update(
                decision_digest=forged["digest"], first_approval=False, baseline_id="ckpt-00000000000000c2"
            )
            for k in ("decision_format", "rollback", "run_options"):
                e.pop(k, None)
    rewrite_ledger(ws, relabel)
    return [("1 downgrade /1 first approval: gate check (strict)", strict(tmp, head, newest)),
            ("1 downgrade: ladder status --trusted-keys", status(tmp))]


def episodes(tmp):
    ws, key, _, _ = world(tmp)
    out = decide(ws, key, "ckpt-00000000000000c9", stage="act", baseline=True, episodes=1)
    res = cli.invoke(
        app,
        [
            "gate",
            "check",
            str(out.decision_path),
            "--trusted-keys",
            str(tmp / "trusted.json"),
            "--policy",
            str(tmp / "ladder.toml"),
        ],
    )
    return [("2 promote with --episodes 1: gate check --trusted-keys --policy", res)]


def rollback(tmp, to_first: bool):
    ws, _, runs, head = world(tmp)
    newest = runs[2].decision_path
    first = Ledger(ws.ledger).entries()[0].as_rollback().model_dump(mode="json")
    target = first if to_first else None
    forged = redigest(newest, lambda d: d.update(rollback_target=target))

    def edit(seq, e):
        if seq == 2:
            e.update(
                decision_digest=forged["digest"], rollback_target=target["checkpoint_id"] if target else None
            )
            if "rollback" in e:
                e["rollback"] = target
    rewrite_ledger(ws, edit)
    res = cli.invoke(app, ["gate", "check", str(newest), "--trusted-keys", str(tmp / "trusted.json"),
                           "--policy", str(tmp / "ladder.toml"), "--ledger-head", head])
    return [(f"3 rollback target {'-> first entry' if to_first else 'set to null'}: gate check", res)]


def stage(tmp):
    ws, *_ = world(tmp)
    rewrite_ledger(ws, lambda seq, e: e.update(stage="chunked") if seq == 2 else None)
    return [("4 entry stage relabelled: ladder status --trusted-keys", status(tmp))]


def nul(tmp):
    ws, _, runs, _ = world(tmp)
    lines = ws.ledger.read_text().splitlines()
    lines[2] = lines[2][:10] + "\x00" + lines[2][11:]
    ws.ledger.write_bytes(("\n".join(lines) + "\n").encode())
    res = cli.invoke(app, ["gate", "check", str(runs[0].decision_path)])
    return [("5 NUL in newest complete entry: gate check", res), ("5 NUL: ladder status", status(tmp))]


def main() -> None:
    rows = []
    for attack in (
        downgrade,
        episodes,
        lambda t: rollback(t, False),
        lambda t: rollback(t, True),
        stage,
        nul,
    ):
        with tempfile.TemporaryDirectory() as tmp:
            try:
                rows += attack(Path(tmp))
            finally:
                os.chdir("/")
    for name, res in rows:
        first = next((line for line in res.stderr.splitlines() if line.startswith(("Error", "Warning"))), "")
        print(f"{name:<66} exit {res.exit_code}  {first[:150]}")


if __name__ == "__main__":
    main()
