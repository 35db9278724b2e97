"""A ladder run's settings: explicit options over a preset's values over the defaults."""

from __future__ import annotations

import pytest

from ilgate.errors import UsageError
from ilgate.ladder.presets import (
    DEFAULT_DAGGER_EPISODES,
    DEFAULT_SEEDS,
    DEFAULT_STAGES,
    DEFAULTS,
    PRESET_STAGES,
    PRESETS,
    LadderSettings,
    check_task,
    ladder_preset,
    resolve_settings,
)


def test_nothing_given_and_no_preset_is_the_defaults():
    assert resolve_settings() == DEFAULTS == LadderSettings(
        stages=DEFAULT_STAGES, seeds=DEFAULT_SEEDS, steps=None, batch_size=None, episodes=None,
        dagger_episodes=DEFAULT_DAGGER_EPISODES)
    assert (DEFAULT_STAGES, DEFAULT_SEEDS, DEFAULT_DAGGER_EPISODES) == (
        ("bc", "chunked", "act", "latent_forecast"),
        3,
        20,
    )


def test_a_preset_fills_what_is_not_given():
    assert resolve_settings(ladder_preset("lift")) == LadderSettings(
        stages=PRESET_STAGES, seeds=3, steps=6000, batch_size=64, episodes=100, dagger_episodes=20)
    assert resolve_settings(ladder_preset("square")).steps == 30000


def test_the_full_size_presets_add_diffusion_after_act():
    assert PRESET_STAGES == ("bc", "chunked", "act", "diffusion", "latent_forecast")
    assert all(PRESETS[p].stages == PRESET_STAGES for p in ("lift", "square"))
    assert "diffusion" not in DEFAULT_STAGES  # the demo's ladder stays within its 15 minutes


@pytest.mark.parametrize("preset", [None, *PRESETS])
def test_explicit_options_win(preset):
    given = dict(stages=["bc", "act+dagger2"], seeds=1, steps=5, batch_size=8, episodes=12, dagger_episodes=4)
    settings = resolve_settings(ladder_preset(preset) if preset else None, **given)
    assert settings == LadderSettings(**{**given, "stages": ("bc", "act+dagger2")})


def test_each_option_overrides_alone():
    lift = ladder_preset("lift")
    assert resolve_settings(lift, seeds=2).model_dump() == {**lift.settings().model_dump(), "seeds": 2}
    assert resolve_settings(None, episodes=30).model_dump() == {**DEFAULTS.model_dump(), "episodes": 30}
    # an explicit empty list of rungs is given (run_ladder refuses it), not "use the default"
    assert resolve_settings(lift, stages=[]).stages == ()


def test_a_preset_is_for_its_own_task():
    check_task("lift", "rel-1", "lift")
    with pytest.raises(UsageError, match=r"^--preset square is for task square; release rel-1 is lift$"):
        check_task("square", "rel-1", "lift")
    with pytest.raises(UsageError, match=r"^unknown preset 'stack'; choose one of lift, square$"):
        check_task("stack", "rel-1", "lift")
