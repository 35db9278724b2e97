"""Full-size ladder runs a user can run unchanged: `ilgate ladder run --preset lift|square`.

A preset fixes what the README's "Full-size runs" promises for a task: the rungs, training seeds,
the matched training budget, and the rollouts per arm of every gate that rolls out (100, so the
simulation gate's Wilson interval is about +/-0.06 wide at 0.95). Explicit options override a
preset's value. The run is resumable: a rung's training picks up its own saved state (and a
finished one returns at once), and a seed's gate run whose report and decision are already in the
workspace and pass `gate check` is reused, so an interrupted run continues where it stopped.
`collect_episodes` is what the README's collect command for the preset uses.
"""

from __future__ import annotations

from ilgate.verdicts import Frozen
from ilgate.errors import UsageError

STAGES = ("bc", "chunked", "act", "latent_forecast")


class LadderPreset(Frozen):
    task: str
    stages: tuple[str, ...]
    seeds: int
    steps: int
    batch_size: int
    episodes: int
    collect_episodes: int
    source: str
    dagger_episodes: int = 20  # rollouts per round of a STAGE+dagger rung


PRESETS: dict[str, LadderPreset] = {
    # Lift at demo size already reaches ~0.8 with chunked (45 episodes, 1,000 steps); 150 episodes
    # and 6,000 steps is the README's full-size budget.
    "lift": LadderPreset(task="lift", stages=STAGES, seeds=3, steps=6000, batch_size=64, episodes=100,
                         collect_episodes=150, source="README full-size recipe (issue 10)"),
    # Square: issue 10's measured curve bends at 0.64 with 201 train episodes and 30,000 steps;
    # the preset is the largest budget measured there, with 300 collected episodes.
    "square": LadderPreset(task="square", stages=STAGES, seeds=3, steps=30000, batch_size=64, episodes=100,
                           collect_episodes=300, source="issue 10's largest measured budget"),
}


def ladder_preset(name: str) -> LadderPreset:
    if name not in PRESETS:
        raise UsageError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}")
    return PRESETS[name]
