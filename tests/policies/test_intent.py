"""The intent rung (seed 001): its objective, its label draw and its instructions, on toy data.

The toy task has two goals, (+1, 0) and (-1, 0), and one start distribution: the initial state
says nothing about which goal an episode went to, so only an instruction can. Half the episodes
go to each; their label is the goal's name.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ilgate.errors import ConfigError
from ilgate.policies import REGISTRY
from ilgate.policies.base import FeatureLayout, Instruction, InstructionKind
from ilgate.policies.intent import INTENT
from ilgate.policies.intent_net import gaussian_kl, labelled_episodes
from ilgate.release.frames import EpisodeArrays

STATE, ACTION = "observation.state", "action"
GOALS = {"east": np.array([1.0, 0.0]), "west": np.array([-1.0, 0.0])}
T = 16


def step(s: np.ndarray, goal: np.ndarray) -> np.ndarray:
    return np.clip(goal - s, -0.08, 0.08)


def toy(n_episodes: int = 40, seed: int = 0):
    rng = np.random.default_rng(seed)
    states, actions, groups = [], [], {}
    for e in range(n_episodes):
        name = "east" if e % 2 == 0 else "west"
        s = rng.normal(0.0, 0.05, size=2)
        for _ in range(T):
            a = step(s, GOALS[name])
            states.append(s.copy())
            actions.append(a)
            s = s + a
        groups[e] = {"operator": name}
    obs, act = np.array(states, np.float32), np.array(actions, np.float32)
    data = EpisodeArrays(columns={STATE: obs, ACTION: act}, starts=np.arange(n_episodes) * T,
                         lengths=np.full(n_episodes, T), episode_index=np.arange(n_episodes))
    layout = FeatureLayout(state_key=STATE, env_state_key=None, action_key=ACTION, observation_keys=(STATE,),
                           dims={STATE: 2, ACTION: 2}, normalization={STATE: "mean_std", ACTION: "mean_std"},
                           fps=10, train_groups=groups)
    stats = {name: {"mean": x.mean(0), "std": x.std(0) + 1e-3, "min": x.min(0), "max": x.max(0)}
             for name, x in ((STATE, obs), (ACTION, act))}
    return data, layout, stats


TINY = {"d_model": 64, "n_layers": 2, "latent_dim": 4, "chunk_size": 4, "n_action_steps": 2, "traj_frames": 8,
        "dropout": 0.0, "beta": 0.05}


@pytest.fixture(scope="module")
def trained():
    data, layout, stats = toy()
    cfg = INTENT.config({**TINY, "label_fraction": 0.25}, layout)
    torch.manual_seed(0)
    policy = INTENT.build(cfg, layout, stats, "cpu")
    source = policy.batches(data)
    before = label_view_kl(policy.module, source)
    opt = torch.optim.AdamW(policy.module.parameters(), lr=2e-3)
    gen = torch.Generator().manual_seed(0)
    kl = []
    for _ in range(600):
        loss, parts = policy.loss(source.batch(torch.randint(len(source), (64,), generator=gen)))
        opt.zero_grad()
        loss.backward()
        opt.step()
        kl.append(parts["kl_loss"])
    return cfg, policy, source, kl, before


def label_view_kl(net, source) -> tuple[float, float]:
    """Mean KL(e(z|label) ‖ e(z|trajectory)) over the labelled episodes, with their own label and
    with the other one."""
    was = net.training
    net.eval()
    with torch.no_grad():
        labelled = source.label >= 0
        traj = net.encode_trajectory(source.traj[labelled])
        own = gaussian_kl(net.encode_label(source.label[labelled]), traj).mean()
        other = gaussian_kl(net.encode_label(1 - source.label[labelled]), traj).mean()
    net.train(was)
    return float(own), float(other)


def roll(policy, start: np.ndarray) -> np.ndarray:
    policy.reset()
    s = start.astype(np.float32)
    for _ in range(T):
        s = s + policy.select_action({STATE: s})
    return s


def test_the_label_draw_honours_the_fraction():
    groups = {e: {"operator": ("a", "b", "c")[e % 3]} for e in range(200)}
    tenth = labelled_episodes(groups, "operator", 0.1, seed=0)
    assert len(tenth) == 20 and tenth == tuple(sorted(tenth))
    assert tenth == labelled_episodes(groups, "operator", 0.1, seed=0)
    assert tenth != labelled_episodes(groups, "operator", 0.1, seed=1)
    assert labelled_episodes(groups, "operator", 1.0, seed=0) == tuple(range(200))
    assert len(labelled_episodes(groups, "operator", 0.001, seed=0)) == 1  # at least one
    # Episodes without the group are never chosen, and the fraction is of all train episodes.
    half = {**{e: {} for e in range(100)}, **{e: {"operator": "a"} for e in range(100, 200)}}
    drawn = labelled_episodes(half, "operator", 0.25, seed=0)
    assert len(drawn) == 50 and min(drawn) >= 100
    assert labelled_episodes(groups, "scene", 0.5, seed=0) == ()


def test_the_config_records_the_labelled_episodes_and_their_labels():
    _, layout, _ = toy()
    cfg = INTENT.config({"label_fraction": 0.1}, layout)
    assert len(cfg.labelled) == 4
    assert all(layout.train_groups[e]["operator"] == name for e, name in cfg.labelled)
    assert cfg.labels == tuple(sorted({name for _, name in cfg.labelled}))


@pytest.mark.parametrize("fraction", [0.0, -0.1, 1.5])
def test_a_label_fraction_outside_0_1_is_refused(fraction):
    _, layout, _ = toy()
    with pytest.raises(ConfigError, match="label_fraction"):
        INTENT.config({"label_fraction": fraction}, layout)


def test_derived_fields_are_not_configurable():
    _, layout, _ = toy()
    with pytest.raises(ConfigError, match="labelled"):
        INTENT.config({"labelled": [[0, "east"]]}, layout)


def test_gaussian_kl_is_zero_for_equal_views_and_matches_the_closed_form():
    a = torch.tensor([[0.5, -1.0, 0.2, 0.0]])  # mean (0.5, -1), log-variance (0.2, 0)
    assert float(gaussian_kl(a, a)) == pytest.approx(0.0, abs=1e-7)
    b = torch.zeros(1, 4)  # N(0, 1)
    mu, var = np.array([0.5, -1.0]), np.exp([0.2, 0.0])
    expected = 0.5 * np.sum(var + mu**2 - 1 - np.log(var))
    assert float(gaussian_kl(a, b)) == pytest.approx(expected, rel=1e-6)


def test_the_kl_term_decreases_in_training(trained):
    """The labelled pairs' term, KL(e(z|label) ‖ e(z|trajectory)), falls to a fraction of its start.
    The other pairs' term, KL(trajectory ‖ initial state), cannot: the start does not tell the goals
    apart, so the Gaussian the initial state gives must cover both goals' z, and the term settles
    near log 2 = 0.69, the bit the start lacks (the training curve, which mixes both, ends there)."""
    _, policy, source, kl, (own_before, _) = trained
    own_after, _ = label_view_kl(policy.module, source)
    assert own_after < 0.25 * own_before
    assert 0.3 < np.mean(kl[-100:]) < 1.2


def test_label_and_trajectory_views_agree_after_training(trained):
    """The label's view and the trajectory's view of a labelled episode sit close in z, and far
    from the other label's."""
    _, policy, source, _, _ = trained
    own, other = label_view_kl(policy.module, source)
    assert own < 0.25 * other


def test_rollouts_follow_the_instructed_goal(trained):
    cfg, policy, _, _, _ = trained
    live = policy.inference()
    start = np.zeros(2)
    ends = {name: roll(live.instructed(Instruction(InstructionKind.LABEL, label=name)), start)
            for name in cfg.labels}
    assert set(ends) == {"east", "west"}
    assert ends["east"][0] > 0.6 and ends["west"][0] < -0.6


def test_a_reference_demonstration_instructs_like_its_label(trained):
    """An unlabelled west-going episode, shown as a reference, sends the rollout west."""
    cfg, policy, _, _, _ = trained
    data, _, _ = toy()
    given = {e for e, _ in cfg.labelled}
    west = next(e for e in range(1, 40, 2) if e not in given)
    reference = {STATE: data.episode(west)[STATE]}
    end = roll(policy.inference().instructed(Instruction(InstructionKind.REFERENCE, reference=reference)),
               np.zeros(2))
    assert end[0] < -0.6


def test_an_uninstructed_or_wrongly_instructed_rung_refuses_to_act(trained):
    cfg, policy, _, _, _ = trained
    live = policy.inference()
    with pytest.raises(ConfigError, match=r"\[instruction\]"):
        live.predict_chunk([{STATE: np.zeros(2, np.float32)}])
    with pytest.raises(ConfigError, match="'north' is not one this checkpoint learned.*east, west"):
        live.instructed(Instruction(InstructionKind.LABEL, label="north"))


def test_only_intent_is_conditioned():
    assert [n for n, s in REGISTRY.items() if s.family == "ilgate.intent"] == ["intent"]
