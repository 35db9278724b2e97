"""`ilgate gate check`: verify a decision (ilgate.report.verify) for CI.

Apart from the other gate commands so that checking a decision imports the verifier only, not
the gates, the policies and torch behind them.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Annotated, Any

import typer

from ilgate.cli.common import JsonOpt, emit, warn
from ilgate.errors import GateFailed, IntegrityError, UsageError
from ilgate.hashing import file_sha256
from ilgate.report.junit import write_junit
from ilgate.report.verify import CheckOptions, check_decision
from ilgate.signing import load_trusted_keys


def _check_options(trusted_keys: Path | None, policy: Path | None, require_baseline: bool,
                   ledger_head: str | None, require_attempts: bool) -> CheckOptions:
    if ledger_head is not None and not re.fullmatch(r"[0-9a-f]{64}", ledger_head):
        raise UsageError(f"--ledger-head must be a full 64-hex-digit digest (`ilgate ladder status` "
                         f"prints it), got {ledger_head!r}")
    if policy is not None and not policy.is_file():
        raise UsageError(f"--policy {policy}: no such gate file")
    return CheckOptions(trusted_keys=load_trusted_keys(trusted_keys) if trusted_keys else None,
                        policy_sha256=file_sha256(policy) if policy else None,
                        policy_path=str(policy) if policy else None,
                        require_baseline=require_baseline, ledger_head=ledger_head,
                        require_attempts=require_attempts)


def _attempt_lines(attempts: dict[str, Any] | None) -> list[str]:
    """The earlier attempts of the decision's checkpoint, one a line (none for a first attempt)."""
    if attempts is None or not attempts["earlier"]:
        return []
    lines = [f"attempt {attempts['number']} of the {attempts['allowed']} allowed; earlier attempts:"]
    for e in attempts["earlier"]:
        episodes = ", ".join(f"{g} {n}" for g, n in (e["episodes"] or {}).items()) or "none"
        lines.append(f"  {e['run_id']}  {e['decision']:<7} gate file {e['gate_file_sha256'][:12]}  "
                     f"episodes: {episodes}")
    return lines


def check_cmd(
    decision: Annotated[Path, typer.Argument(help="A reports/<run_id>/decision.json.")],
    junit: Annotated[Path | None, typer.Option("--junit", help="Also write JUnit XML (green exactly when "
                                               "the check exits 0).")] = None,
    trusted_keys: Annotated[Path | None, typer.Option(
        "--trusted-keys", help="Public keys the decision must be signed by (JSON; `ilgate keys generate "
                               "--trusted-keys` writes it). Unsigned or unknown key: exit 1.")] = None,
    policy: Annotated[Path | None, typer.Option(
        "--policy", help="The gate file the decision must have been made under (its sha256), e.g. the "
                         "repository's gates/ladder.toml. Another: exit 3.")] = None,
    require_baseline: Annotated[bool, typer.Option(
        "--require-baseline", help="Refuse a first approval (promoted with no baseline): exit 3.")] = False,
    ledger_head: Annotated[str | None, typer.Option(
        "--ledger-head", help="A ledger head digest CI expects the ledger to still contain "
                              "(truncation or rewrite: exit 1).")] = None,
    require_attempts: Annotated[bool, typer.Option(
        "--require-attempts", help="Refuse a promotion that records no attempts (made before the attempt "
                                   "log): exit 3.")] = False,
    as_json: JsonOpt = False,
) -> None:
    """Verify digests, files, the verdict (re-derived), the ledger, the attempt log and
    signatures: 0 intact and promoted, 3 intact but refused, 1 altered, unreadable or unauthenticated."""
    result = check_decision(decision, _check_options(trusted_keys, policy, require_baseline, ledger_head,
                                                     require_attempts))
    if junit is not None:
        write_junit(junit, result)
    attempts = result.attempts()
    payload = {"decision_path": str(decision), "intact": result.intact, "decision": result.verdict,
               "checkpoint_id": result.parsed.checkpoint_id if result.parsed else None,
               "first_approval": bool(result.parsed and result.parsed.first_approval),
               "signed_by": result.signed_by, "problems": result.problems, "refusals": result.refusals,
               "warnings": result.notes, "files_checked": result.files_checked,
               "ledger_seq": result.entry.seq if result.entry else None, "attempt": attempts}
    if result.problems:
        if as_json:
            emit(True, payload)
        raise IntegrityError("; ".join(result.problems))
    auth = f"signed by {result.signed_by}" if result.signed_by else "unauthenticated"
    emit(as_json, payload, "\n".join([f"{result.parsed.run_id}: intact ({result.files_checked} files "
                                      f"verified, {auth}), decision {result.summary()}",
                                      *_attempt_lines(attempts)]))
    for note in result.notes:
        warn(note)
    if result.refusals:
        raise GateFailed("; ".join(result.refusals))


def register(app: typer.Typer) -> None:
    app.command("check")(check_cmd)
