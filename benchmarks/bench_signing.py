"""The cost of signed evidence: ms per decision to sign and to verify, and what a signed
`gate check` adds to an unsigned one.

    .venv/bin/python benchmarks/bench_signing.py [--n 2000] [--checks 20] [--entries 20] [--json OUT]

Primitives: ``SigningKey.sign`` and ``signing.verify`` of one decision statement (Ed25519,
``cryptography``), each timed over ``--n`` calls. In context: a gate run recording a promotion
(``record_promotion``: the ledger append under its lock plus the rewritten decision.json) with
and without a key, and ``check_decision`` on that decision with and without trusted keys, on a
small workspace (tests/gates/fakes: three scripted gates, an ``--entries``-entry signed ledger),
so the ratio is against the same check's own digests, file hashes and re-derivation. Issue 19's
figure is ``--entries 100``: the signed statement grew from 8 to 18 fields.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests.gates.fakes

from tests.gates.fakes import ladder_text, make_inputs, make_workspace, registry  # noqa: E402

from ilgate.decision import read_decision  # noqa: E402
from ilgate.gates.runner import run_gates  # noqa: E402
from ilgate.ledger import Ledger, record_promotion  # noqa: E402
from ilgate.report.verify import CheckOptions, check_decision  # noqa: E402
from ilgate.signing import (  # noqa: E402
    generate_key,
    load_signing_key,
    load_trusted_keys,
    statement,
    verify,
    write_trusted_keys,
)


def _ms(fn, n: int) -> dict[str, float]:
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    times.sort()
    return {"p50_ms": statistics.median(times), "p95_ms": times[int(0.95 * (len(times) - 1))],
            "mean_ms": statistics.fmean(times)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2000)
    ap.add_argument("--checks", type=int, default=20)
    ap.add_argument("--entries", type=int, default=20, help="signed ledger entries before the checked one")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        pub = generate_key(tmp / "keys" / "ci.pem")
        key = load_signing_key(tmp / "keys" / "ci.pem")
        write_trusted_keys(tmp / "trusted.json", [pub])
        trusted = load_trusted_keys(tmp / "trusted.json")
        stmt = statement(
            decision_format="ilgate.decision/3", decision_digest="d" * 64, decision="promote",
            first_approval=False, baseline_id="ckpt-0123456789abcde0",
            rollback_target={"checkpoint_id": "ckpt-0123456789abcde0", "stage": "bc", "run_id": "run-0",
                             "ledger_seq": 40, "ledger_digest": "e" * 64},
            ladder="default", task="lift", stage="chunked", run_id="run-0123456789abcdef",
            checkpoint_id="ckpt-0123456789abcdef", release_id="rel-0123456789abcdef",
            processor_id="proc-0123456789abcdef", gate_file_digest="a" * 64, report_digest="b" * 64,
            run_options={"only": None, "episodes": None, "keep_going": False},
            ledger_sequence=41, ledger_previous="c" * 64,
        )
        sig = key.sign(stmt)
        out = {
            "sign": _ms(lambda: key.sign(stmt), args.n),
            "verify": _ms(lambda: verify(stmt, sig, trusted), args.n),
        }

        ws = make_workspace(tmp / "ws")
        reg = registry()
        for i in range(args.entries):  # a ledger with history: check verifies every signed entry
            run_gates(make_inputs(ws, ladder_text(), reg, candidate_id=f"ckpt-{i:016x}"), registry=reg,
                      signing_key=key)
        last = run_gates(
            make_inputs(ws, ladder_text(), reg, candidate_id="ckpt-00000000000000ff"),
            registry=reg,
            record=False,
        )
        decision = read_decision(json.loads(last.decision_path.read_text()))
        ledger = Ledger(ws.ledger)
        rel = f"reports/{last.run_id}/decision.json"
        # Each recording appends: alternate unsigned / signed on fresh copies of the ledger.
        base = ws.ledger.read_bytes()

        def record(k):
            ws.ledger.write_bytes(base)
            record_promotion(ledger, decision, last.decision_path, rel, k)

        out["record_unsigned"] = _ms(lambda: record(None), args.checks)
        out["record_signed"] = _ms(lambda: record(key), args.checks)
        plain, signed = CheckOptions(), CheckOptions(trusted_keys=trusted)
        assert check_decision(last.decision_path, signed).exit_code == 0
        out["check_unsigned"] = _ms(lambda: check_decision(last.decision_path, plain), args.checks)
        out["check_trusted"] = _ms(lambda: check_decision(last.decision_path, signed), args.checks)
        # With a baseline the re-derivation re-runs each change bound's paired test.
        compared = run_gates(
            make_inputs(ws, ladder_text(), reg, candidate_id="ckpt-00000000000000fe", baseline=True),
            registry=reg,
            signing_key=key,
        )
        assert check_decision(compared.decision_path, signed).exit_code == 0
        out["check_trusted_with_baseline"] = _ms(
            lambda: check_decision(compared.decision_path, signed), args.checks
        )
        out["ledger_entries"] = len(ledger.entries())
    out["check_overhead_ratio"] = out["check_trusted"]["p50_ms"] / out["check_unsigned"]["p50_ms"]
    for name in ("sign", "verify", "record_unsigned", "record_signed", "check_unsigned", "check_trusted",
                 "check_trusted_with_baseline"):
        r = out[name]
        print(f"{name:<28} p50 {r['p50_ms']:8.3f} ms   p95 {r['p95_ms']:8.3f} ms")
    print(f"gate check --trusted-keys / without: {out['check_overhead_ratio']:.3f} "
          f"({out['ledger_entries']} signed ledger entries verified)")
    if args.json:
        args.json.write_text(json.dumps(out, indent=2, sort_keys=True) + "\n")


if __name__ == "__main__":
    main()
