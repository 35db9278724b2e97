"""Full-size ladder runs a user can run unchanged: `ilgate ladder run --preset lift|square`.

A preset fixes what the README's "Full-size runs" promises for a task: the rungs, training seeds,
the matched training budget, and the rollouts per arm of every gate that rolls out (100, so the
simulation gate's Wilson interval is about +/-0.06 wide at 0.95). Explicit options override a
preset's value. The run is resumable: a rung's training picks up its own saved state (and a
finished one returns at once), and a seed's gate run whose report and decision are already in the
workspace and pass `gate check` is reused, so an interrupted run continues where it stopped.
`collect_episodes` is what the README's collect command for the preset uses.

`resolve_settings` merges a preset (or none) with the options given explicitly into the settings
of one ladder run; `check_task` refuses a preset for a release of another task.
"""

from __future__ import annotations

from collections.abc import Sequence

from pydantic import Field

from ilgate.errors import UsageError
from ilgate.verdicts import Frozen

# The ladder's defaults, with or without a preset: the one place each is written.
DEFAULT_STAGES = ("bc", "chunked", "act", "latent_forecast")  # rungs, lowest first
# The full-size presets' rungs add diffusion after act. Not a default: its training (as long as
# act's, three seeds) and its denoised chunks (56 ms each on one core against act's 3 ms, every
# rollout of every gate) would take `make demo` past its 15 minutes; `--stages` adds it to any run.
PRESET_STAGES = ("bc", "chunked", "act", "diffusion", "latent_forecast")
DEFAULT_SEEDS = 3  # training seeds per rung
DEFAULT_DAGGER_EPISODES = 20  # rollouts per DAgger round of a STAGE+dagger rung


class LadderSettings(Frozen):
    """What one ladder run trains and gates with: a preset's values (or the defaults) under the
    options given explicitly."""

    stages: tuple[str, ...] = Field(description="rung names, lowest first (STAGE or STAGE+daggerR)")
    seeds: int = Field(description="training seeds per rung")
    steps: int | None = Field(description="optimizer steps, the same for every rung; None: stages' default")
    batch_size: int | None = Field(description="frames per step, every rung; None: the stages' default")
    episodes: int | None = Field(description="rollouts per arm in gates that roll out; None: the gate file's")
    dagger_episodes: int = Field(description="rollouts per DAgger round of a STAGE+dagger rung")


DEFAULTS = LadderSettings(stages=DEFAULT_STAGES, seeds=DEFAULT_SEEDS, steps=None, batch_size=None,
                          episodes=None, dagger_episodes=DEFAULT_DAGGER_EPISODES)


class LadderPreset(Frozen):
    task: str
    stages: tuple[str, ...]
    seeds: int
    steps: int
    batch_size: int
    episodes: int
    collect_episodes: int
    source: str
    dagger_episodes: int = DEFAULT_DAGGER_EPISODES

    def settings(self) -> LadderSettings:
        return LadderSettings(**self.model_dump(include=set(LadderSettings.model_fields)))


PRESETS: dict[str, LadderPreset] = {
    # Lift at demo size already reaches ~0.8 with chunked (45 episodes, 1,000 steps); 150 episodes
    # and 6,000 steps is the README's full-size budget.
    "lift": LadderPreset(task="lift", stages=PRESET_STAGES, seeds=3, steps=6000, batch_size=64, episodes=100,
                         collect_episodes=150, source="README full-size recipe (issue 10)"),
    # Square: issue 10's measured curve bends at 0.64 with 201 train episodes and 30,000 steps;
    # the preset is the largest budget measured there, with 300 collected episodes.
    "square": LadderPreset(task="square", stages=PRESET_STAGES, seeds=3, steps=30000, batch_size=64,
                           episodes=100, collect_episodes=300, source="issue 10's largest measured budget"),
}


def ladder_preset(name: str) -> LadderPreset:
    if name not in PRESETS:
        raise UsageError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}")
    return PRESETS[name]



def resolve_settings(preset: LadderPreset | None = None, *, stages: Sequence[str] | None = None,
                     seeds: int | None = None, steps: int | None = None, batch_size: int | None = None,
                     episodes: int | None = None, dagger_episodes: int | None = None) -> LadderSettings:
    """Each setting from its explicit option (None: not given), else the preset's, else the default.

    Values are not validated here: `run_ladder` refuses a bad one with its own message.
    """
    given = {"stages": stages, "seeds": seeds, "steps": steps, "batch_size": batch_size, "episodes": episodes,
             "dagger_episodes": dagger_episodes}
    base = preset.settings() if preset is not None else DEFAULTS
    return LadderSettings(**{**base.model_dump(), **{k: v for k, v in given.items() if v is not None}})


def check_task(name: str, release_id: str, task: str) -> None:
    """A preset is sized for one task: refuse it for a release of another."""
    preset = ladder_preset(name)
    if task != preset.task:
        raise UsageError(f"--preset {name} is for task {preset.task}; release {release_id} is {task}")
