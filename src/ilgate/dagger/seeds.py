"""DAgger's rollout seeds: disjoint from every gate's evaluation seeds and from every seed that
produced an episode of the release (a correction round on test placements leaks the test set)."""

from __future__ import annotations

from collections.abc import Sequence

from ilgate.errors import SplitError
from ilgate.gate_file import GateFile
from ilgate.gates import GATES
from ilgate.gates.runner import held_out_seeds
from ilgate.release.manifest import ReleaseManifest

DAGGER_SEED = 50_000_000  # first rollout seed of round 1; far from the gates' 1e6 / 2e6 / 3e6 blocks
ROUND_STRIDE = 1_000_000  # round r starts at DAGGER_SEED + (r - 1) * ROUND_STRIDE


def evaluation_seed_blocks(ladder: GateFile, release: ReleaseManifest, gate_episodes: int | None,
                           headroom: int) -> dict[str, range]:
    """Gate -> a block of seeds that holds every seed it can evaluate on, for this release and for
    any child that adds up to ``headroom`` seeds (the runner skips a release's seeds, which
    shifts the end of a gate's range)."""
    used = {ep.seed for ep in release.episodes if ep.seed is not None}
    blocks = {}
    for cfg in ladder.gates:
        opts = cfg.options
        n, start = getattr(opts, "episodes", None), getattr(opts, "seed", None)
        if n is None or start is None:
            continue  # no rollouts: the seed samples frames, not placements
        if gate_episodes is not None and cfg.name in GATES and GATES[cfg.name].episodes_override:
            n = gate_episodes
        blocks[cfg.name] = range(start, start + n + len(used) + headroom)
    return blocks


def dagger_seeds(release: ReleaseManifest, ladder: GateFile, round_: int, n: int, *,
                 gate_episodes: int | None = None, headroom: int = 0) -> tuple[int, ...]:
    """``n`` rollout seeds for round ``round_``: none produced an episode of the release (any split:
    a correction round on test placements is a leak), none is any gate's evaluation seed."""
    used = {ep.seed for ep in release.episodes if ep.seed is not None}
    blocks = evaluation_seed_blocks(ladder, release, gate_episodes, headroom + n)
    seeds, s = [], DAGGER_SEED + (round_ - 1) * ROUND_STRIDE
    while len(seeds) < n:
        if s not in used and not any(s in b for b in blocks.values()):
            seeds.append(s)
        s += 1
    check_disjoint(seeds, release, ladder, gate_episodes)
    return tuple(seeds)


def check_disjoint(seeds: Sequence[int], release: ReleaseManifest, ladder: GateFile,
                   gate_episodes: int | None) -> None:
    """Refuse rollout seeds that a gate evaluates on or that are the release's (test split first)."""
    mine = set(seeds)
    test = {ep.seed for ep in release.episodes if ep.split == "test" and ep.seed is not None}
    if mine & test:
        raise SplitError(f"DAgger seed(s) {sorted(mine & test)[:5]} are test-split placements of "
                         f"{release.release_id}: a correction round there leaks the test set")
    for cfg in ladder.gates:
        n, start = getattr(cfg.options, "episodes", None), getattr(cfg.options, "seed", None)
        if n is None or start is None:
            continue
        if gate_episodes is not None and cfg.name in GATES and GATES[cfg.name].episodes_override:
            n = gate_episodes
        hit = mine & set(held_out_seeds(release, start, n))
        if hit:
            raise SplitError(f"DAgger seed(s) {sorted(hit)[:5]} are evaluation seeds of gate {cfg.name}")
