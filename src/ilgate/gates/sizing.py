"""Are a gate file's episodes enough for its interval bounds? (`gate plan`, `gate run`'s warning)

A value bound on a Wilson lower bound (``success_rate.ci_low >= 0.5``) asks the episodes to
*show* a success rate, so it has a sample size: with n episodes the bound is met only from
``k_min`` successes on, and never at all when even n/n gives a lower bound below it. The
warning judges n against a reference policy halfway between the bound and perfect
(true success ``(1 + lower) / 2``, e.g. 0.75 for a bound of 0.5): fewer episodes than
:func:`ilgate.statistics.episodes_for` gives for it at 80 % power, and a good policy is
likely to be refused for want of evidence rather than for being bad.
"""

from __future__ import annotations

from collections.abc import Mapping

from ilgate.gates.base import Gate, GateConfig
from ilgate.statistics import POWER, episodes_for, successes_needed, wilson, wilson_low_probability

INTERVAL_SUFFIX = ".ci_low"


def gate_episodes(cfg: GateConfig, gate: Gate, override: int | None) -> int | None:
    """The rollouts ``cfg``'s gate runs per arm (``--episodes`` where the gate scales with it)."""
    episodes = getattr(cfg.options, "episodes", None)
    if episodes is None:
        return None
    return override if override is not None and gate.episodes_override else episodes


def too_few_episodes(gates: tuple[GateConfig, ...], registry: Mapping[str, Gate],
                     override: int | None = None) -> list[str]:
    """One line per interval bound the episodes run cannot reasonably meet (empty: none)."""
    lines = []
    for cfg in gates:
        gate = registry.get(cfg.name)
        n = gate_episodes(cfg, gate, override) if gate else None
        if not n:
            continue
        for t in cfg.thresholds:
            if t.kind != "value" or t.lower is None or not t.metric.endswith(INTERVAL_SUFFIX):
                continue
            if not 0.0 < t.lower < 1.0:
                continue
            expect = (1.0 + t.lower) / 2
            wanted = episodes_for(t.lower, expect, POWER)
            k = successes_needed(n, t.lower)
            if k is None:
                lines.append(
                    f"gate {cfg.name} runs {n} episode(s): even {n}/{n} successes give "
                    f"{t.metric} {wilson(n, n)[0]:.3f} < {t.lower:g}, so {t.describe()} cannot pass "
                    f"(`ilgate gate plan --target {t.lower:g} --expect {expect:g}`: {wanted} episodes)"
                )
            elif n < wanted:
                p = wilson_low_probability(n, expect, t.lower)
                lines.append(
                    f"gate {cfg.name} runs {n} episode(s): {t.describe()} needs {k}/{n} successes, "
                    f"which a policy of true success {expect:g} reaches with probability {p:.2f} "
                    f"(`ilgate gate plan --target {t.lower:g} --expect {expect:g}`: {wanted} episodes "
                    f"for {POWER:.0%})"
                )
    return lines
