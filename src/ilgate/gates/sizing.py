"""Are a gate file's episodes enough for its bounds? (`gate plan`, `gate run`'s warning)

A value bound on an exact lower bound (``success_rate.ci_low >= 0.5``, Clopper-Pearson) asks the episodes to
*show* a success rate, so it has a sample size: with n episodes the bound is met only from
``k_min`` successes on, and never at all when even n/n gives a lower bound below it. The
warning judges n against a reference policy halfway between the bound and perfect
(true success ``(1 + lower) / 2``, e.g. 0.75 for a bound of 0.5): when such a policy reaches the
bound with less than 80 % probability at the n run, a good policy is likely to be refused for
want of evidence rather than for being bad.

A change bound on success (``success_rate - baseline >= -0.15``) is a non-inferiority test on
the matched seeds (ilgate.noninferiority): below :func:`~ilgate.noninferiority.fewest_pairs` it
cannot pass at all, whatever the candidate does, and its power for a candidate *equal* to the
baseline depends on how often the two disagree on a seed. The warning judges it at
``REFERENCE_DISCORDANCE`` (an equal candidate disagreeing with its baseline on 15 % of the seeds:
two checkpoints of ~0.9 success whose failures are half shared; `gate plan --discordance` sizes
for another).
"""

from __future__ import annotations

from collections.abc import Mapping

from ilgate import noninferiority
from ilgate.errors import ConfigError
from ilgate.gate_file import GateFile
from ilgate.gates.base import Gate, GateConfig
from ilgate.statistics import (
    POWER,
    VALUE_ALPHA,
    bound_probability,
    episodes_for,
    exact_interval,
    successes_needed,
)
from ilgate.verdicts import Direction, Threshold

INTERVAL_SUFFIX = ".ci_low"
REFERENCE_DISCORDANCE = 0.15


def gate_episodes(cfg: GateConfig, gate: Gate, override: int | None) -> int | None:
    """The rollouts ``cfg``'s gate runs per arm (``--episodes`` where the gate scales with it); a
    sequential gate's maximum."""
    episodes = getattr(cfg.options, "episodes", None)
    if episodes is None:
        return None
    return override if override is not None and gate.episodes_override else episodes


def change_margin(t: Threshold) -> float | None:
    """The margin a binary change bound tests (signed as a gain: candidate - baseline >= margin)."""
    if t.kind != "change" or t.absolute is None or t.relative is not None:
        return None
    return t.absolute if t.direction == Direction.HIGHER_IS_BETTER else -t.absolute


def too_few_episodes(gates: tuple[GateConfig, ...], registry: Mapping[str, Gate],
                     override: int | None = None, attempts: int = 1,
                     value_attempts: int | None = None) -> list[str]:
    """One line per bound the episodes run cannot reasonably meet (empty: none). ``attempts``
    divides every bound's level; ``value_attempts`` (default: the same) the value bounds' alone
    (a ladder's own runs share theirs among its rungs)."""
    lines = []
    for cfg in gates:
        gate = registry.get(cfg.name)
        n = gate_episodes(cfg, gate, override) if gate else None
        if not n or gate is None:
            continue
        for t in cfg.thresholds:
            if t.kind == "value":
                line = _value_line(cfg.name, t, n, value_attempts or attempts)
            elif t.metric in gate.paired_binary:
                line = _change_line(cfg.name, t, n, attempts)
            else:
                line = None
            if line:
                lines.append(line)
    return lines


def _value_line(gate: str, t: Threshold, n: int, attempts: int = 1) -> str | None:
    if t.lower is None or not t.metric.endswith(INTERVAL_SUFFIX) or not 0.0 < t.lower < 1.0:
        return None
    expect = (1.0 + t.lower) / 2
    alpha = VALUE_ALPHA / attempts
    wanted = episodes_for(t.lower, expect, POWER)
    k = successes_needed(n, t.lower, alpha)
    if k is None:
        return (f"gate {gate} runs {n} episode(s): even {n}/{n} successes give "
                f"{t.metric} {exact_interval(n, n, alpha)[0]:.3f} < {t.lower:g}, so {t.describe()} cannot "
                f"pass (`ilgate gate plan --target {t.lower:g} --expect {expect:g}`: {wanted} episodes)")
    p = bound_probability(n, expect, t.lower, alpha)
    if p >= POWER:
        return None
    return (f"gate {gate} runs {n} episode(s): {t.describe()} needs {k}/{n} successes, "
            f"which a policy of true success {expect:g} reaches with probability {p:.2f} "
            f"(`ilgate gate plan --target {t.lower:g} --expect {expect:g}`: {wanted} episodes "
            f"for {POWER:.0%})")


def _change_line(gate: str, t: Threshold, n: int, attempts: int) -> str | None:
    margin = change_margin(t)
    if margin is None or not -1.0 < margin < 1.0:
        return None
    alpha = noninferiority.ALPHA / attempts
    plan_cmd = (f"`ilgate gate plan --margin {margin:g} --discordance {REFERENCE_DISCORDANCE:g}`")
    if noninferiority.p_value(0, 0, n, margin) > alpha:
        first = noninferiority.fewest_pairs(margin, alpha)
        return (f"gate {gate} runs {n} episode(s): {t.describe()} cannot pass at all — even a candidate "
                f"that matches the baseline on every seed needs {first or 'more than 400'} matched episodes "
                f"to show it at one-sided alpha {alpha:.3g} ({plan_cmd})")
    p = noninferiority.power(n, margin, REFERENCE_DISCORDANCE, alpha=alpha, points=101)
    if p >= POWER:
        return None
    return (f"gate {gate} runs {n} episode(s): {t.describe()} is shown for a candidate equal to its "
            f"baseline (disagreeing on {REFERENCE_DISCORDANCE:.0%} of seeds) with probability {p:.2f} "
            f"({plan_cmd} for {POWER:.0%})")


def sizing_warnings(ladder: GateFile, gates: tuple[GateConfig, ...], registry: Mapping[str, Gate],
                    override: int | None = None, share: int = 1) -> list[str]:
    """:func:`too_few_episodes` for a run of ``gates`` under ``ladder`` (its attempts, times the
    rungs sharing the level in a ladder run); a ConfigError with the first line when the gate
    file says ``strict``, before anything rolls out."""
    lines = too_few_episodes(gates, registry, override, attempts=ladder.attempts,
                             value_attempts=ladder.attempts * share)
    if lines and ladder.strict:
        more = f" (and {len(lines) - 1} more)" if len(lines) > 1 else ""
        raise ConfigError(f"{lines[0]}{more}; the gate file says [ladder] strict = true")
    return lines
