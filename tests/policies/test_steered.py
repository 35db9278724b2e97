"""Seed 002's steering loop on toy parts where the right answer is known, the primitive library as
the seed defines it, the progress targets, the parts' networks, and the corrupted-part wrappers."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ilgate.efficacy.perturb import InvertedValue, ScrambledWorld
from ilgate.errors import ConfigError
from ilgate.policies.base import InferencePolicy
from ilgate.policies.steer_models import (
    ValueConfig,
    ValueNet,
    WorldModelConfig,
    WorldModelNet,
    progress_targets,
)
from ilgate.policies.steered import PartRef, SteeredPolicy, SteeringConfig
from ilgate.release.frames import EpisodeArrays
from ilgate.release.robot import RobotCard, osc_pose_card
from ilgate.train.steer import primitives_for

K, A = 6, 7
STD = np.array([0.2, 0.3, 0.4, 0.05, 0.05, 0.05, 0.9])


class ConstantBase(InferencePolicy):
    """A deterministic base: the same chunk (a slow +y drift, gripper closed) for every observation."""

    def __init__(self):
        self.chunk = np.zeros((K, A))
        self.chunk[:, 1] = 0.01
        self.chunk[:, 6] = 0.7

    def reset(self):
        pass

    def predict_chunk(self, history):
        return self.chunk.copy()

    def select_action(self, obs):
        return self.chunk[0]


class IntegratorWorld:
    """obs = the end-effector position (3,); imagining adds each step's dx, dy, dz."""

    def observations(self, frames):
        return torch.tensor(np.stack([f["x"] for f in frames]), dtype=torch.float32)

    def actions(self, raw):
        return torch.as_tensor(np.asarray(raw, dtype=np.float32))

    def imagine(self, obs, actions):
        return obs[:, None, :] + torch.cumsum(actions[..., :3], dim=1)


class GoalValue:
    """Progress = closeness to the goal (0.3, 0, 0)."""

    goal = torch.tensor([0.3, 0.0, 0.0])

    def observations(self, frames):
        return torch.tensor(np.stack([f["x"] for f in frames]), dtype=torch.float32)

    def score(self, obs):
        return 1.0 - (obs - self.goal).norm(dim=-1)


def ref(stage: str) -> PartRef:
    return PartRef(checkpoint_id=f"ckpt-{stage[:4]:0<16}"[:21], content_digest="0" * 64, stage=stage)


def config(candidates=1, sampler="single", noise=None, primitives=True, scale=1.0) -> SteeringConfig:
    prims = primitives_for(osc_pose_card(), STD, -np.ones(A), np.ones(A), scale) if primitives else ()
    return SteeringConfig(
        base=ref("chunked"),
        world_model=ref("world_model"),
        value=ref("value"),
        candidates=candidates,
        sampler=sampler,
        noise_scale=noise,
        horizon=4,
        primitives="default" if primitives else "none",
        primitive_set=prims,
        motion_dims=(0, 1, 2, 3, 4, 5),
        gripper_dims=(6,),
        action_std=tuple(STD),
        seed=3,
    )


def steered(cfg: SteeringConfig) -> SteeredPolicy:
    return SteeredPolicy(
        cfg,
        ConstantBase(),
        IntegratorWorld(),
        GoalValue(),
        chunk_size=K,  # type: ignore[arg-type]
        n_action_steps=3,
    )


HISTORY = [{"x": np.zeros(3, dtype=np.float32)}]


def test_primitives_are_the_seeds_library_in_this_robots_units():
    prims = primitives_for(osc_pose_card(), STD, -np.ones(A), np.ones(A), 1.5)
    assert [p.name for p in prims] == ["+x", "-x", "+y", "-y", "+z", "-z", "gripper_open", "gripper_close"]
    assert prims[0].motion == {0: pytest.approx(1.5 * 0.2)} and prims[3].motion == {
        1: pytest.approx(-1.5 * 0.3)
    }
    assert prims[4].motion == {2: pytest.approx(1.5 * 0.4)} and prims[0].grippers is None
    assert prims[6].grippers == {6: -1.0} and prims[7].grippers == {6: 1.0} and prims[6].motion == {}


def test_each_primitive_is_one_constant_motion_over_the_whole_chunk():
    pol = steered(config())
    cands, sources = pol.candidates(HISTORY)
    assert (
        cands.shape == (9, K, A)
        and sources[0] == "policy"
        and sources[1:] == ["+x", "-x", "+y", "-y", "+z", "-z", "gripper_open", "gripper_close"]
    )
    plus_x = cands[1]
    assert np.allclose(plus_x[:, 0], 0.2) and np.allclose(plus_x[:, 1:6], 0.0)
    assert np.allclose(plus_x[:, 6], 0.7)  # a translation keeps the gripper where the base has it
    assert np.allclose(cands[7][:, :6], 0.0) and np.allclose(cands[7][:, 6], -1.0)  # gripper_open: no motion


def test_a_joint_space_has_no_cartesian_primitives():
    card = RobotCard(
        action_kind="joint_position",
        names=("a", "b", "gripper"),
        units=("rad", "rad", "m"),
        grippers=("gripper",),
    )
    with pytest.raises(ConfigError, match="joint_position.*--primitives none"):
        primitives_for(card, np.ones(3), np.zeros(3), np.ones(3), 1.0)


def test_the_chosen_chunk_is_the_argmax_of_the_scores():
    pol = steered(config())
    cands, sources = pol.candidates(HISTORY)
    scores, predicted, v_now = pol.scores(HISTORY, cands)
    # Known answer: +x (0.2 a step for 4 imagined steps) runs towards the goal at x = 0.3.
    expected = [
        1.0 - np.linalg.norm(np.cumsum(c[:4, :3], axis=0) - [0.3, 0, 0], axis=1) - v_now for c in cands
    ]
    assert np.allclose(scores, [e.sum() for e in expected], atol=1e-5)
    chunk = pol.predict_chunk(HISTORY)
    assert sources[int(np.argmax(scores))] == "+x"
    assert np.allclose(chunk, cands[1])
    assert pol.episode_log()["chosen"] == {"+x": 1}


def test_ties_keep_the_bases_own_chunk():
    class Flat(GoalValue):
        def score(self, obs):
            return torch.zeros(obs.shape[:-1])

    pol = SteeredPolicy(config(), ConstantBase(), IntegratorWorld(), Flat(), K, 3)  # type: ignore[arg-type]
    assert np.allclose(pol.predict_chunk(HISTORY), ConstantBase().chunk)
    assert pol.episode_log()["chosen"] == {"policy": 1}


def test_perturbed_candidates_offset_only_the_motion_and_repeat_with_the_seed():
    pol = steered(config(candidates=4, sampler="perturbed", noise=0.5, primitives=False))
    cands, sources = pol.candidates(HISTORY)
    assert sources == ["policy"] * 4 and np.allclose(cands[0], ConstantBase().chunk)
    offsets = cands[1:] - cands[0]
    assert np.allclose(offsets[:, :, 6], 0.0)  # the gripper is never perturbed
    assert np.allclose(offsets, offsets[:, :1])  # one offset for the whole chunk
    assert np.abs(offsets[:, 0, :6]).max() > 0
    again, _ = steered(config(candidates=4, sampler="perturbed", noise=0.5, primitives=False)).candidates(
        HISTORY
    )
    assert np.array_equal(cands, again)
    pol.predict_chunk(HISTORY)  # the next decision draws afresh
    later, _ = pol.candidates(HISTORY)
    assert not np.allclose(later[1:], cands[1:])


def test_realised_progress_is_checked_against_the_prediction():
    pol = steered(config())
    pol.predict_chunk(HISTORY)  # chooses +x: predicted progress rises
    moved = [*HISTORY, *({"x": np.array([0.2 * t, 0, 0], dtype=np.float32)} for t in (1, 2, 3))]
    pol.predict_chunk(moved)  # 3 ticks later, the real observation moved as imagined
    log = pol.episode_log()
    assert log["checked"] == 1 and log["agreed"] == 1
    assert log["realised_gain"] == pytest.approx(log["predicted_gain"], abs=1e-5)
    pol.reset()
    pol.predict_chunk(HISTORY)
    pol.predict_chunk([*HISTORY, *({"x": np.array([-0.1, 0, 0], dtype=np.float32)} for _ in range(3))])
    assert pol.episode_log()["agreed"] == 0 and pol.episode_log()["checked"] == 1


def test_corrupted_parts_change_the_choice():
    clean = steered(config())
    cands, _ = clean.candidates(HISTORY)
    scores, _, _ = clean.scores(HISTORY, cands)
    inverted = clean.with_parts(value=InvertedValue(GoalValue()))
    assert np.allclose(inverted.predict_chunk(HISTORY), cands[int(np.argmin(scores))])
    scrambled = clean.with_parts(world=ScrambledWorld(IntegratorWorld()))
    # Candidate c is scored by candidate c-1's imagined outcome: the best is the one after +x's.
    assert np.allclose(scrambled.predict_chunk(HISTORY), cands[(int(np.argmax(scores)) + 1) % len(cands)])


def arrays(lengths, phase=None) -> EpisodeArrays:
    cols = {} if phase is None else {"phase": np.asarray(phase, dtype=np.float32)[:, None]}
    starts = np.cumsum([0, *lengths[:-1]])
    return EpisodeArrays(
        columns=cols,
        starts=np.asarray(starts),
        lengths=np.asarray(lengths),
        episode_index=np.arange(len(lengths)),
    )


def test_progress_from_time_and_from_phases():
    assert np.allclose(progress_targets(arrays([5]), 0), [0, 0.25, 0.5, 0.75, 1.0])
    got = progress_targets(arrays([6], phase=[0, 0, 1, 1, 1, 2]), 3)
    assert np.allclose(got, [0, 1 / 6, 1 / 3, 1 / 3 + 1 / 9, 1 / 3 + 2 / 9, 2 / 3])
    assert np.all(np.diff(got) > 0)


def test_the_world_model_learns_a_known_integrator():
    torch.manual_seed(0)
    cfg = WorldModelConfig(obs_dim=2, action_dim=2, horizon=3, latent_dim=16, d_model=64)
    net = WorldModelNet(cfg)
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    for _ in range(400):
        obs = torch.randn(128, 2)
        act = torch.randn(128, 3, 2) * 0.3
        future = obs[:, None] + torch.cumsum(act, dim=1)
        batch = {
            "obs": obs,
            "action": act,
            "future": future,
            "future_valid": torch.ones(128, 3, dtype=torch.bool),
        }
        loss, _ = net.loss(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
    obs, act = torch.randn(256, 2), torch.randn(256, 3, 2) * 0.3
    with torch.no_grad():
        pred = net.rollout(obs, act)[1]
    truth = obs[:, None] + torch.cumsum(act, dim=1)
    err = (pred - truth).pow(2).mean().item()
    copy = (obs[:, None] - truth).pow(2).mean().item()
    assert err < 0.25 * copy


def test_the_value_net_is_bounded_progress():
    v = ValueNet(ValueConfig(obs_dim=3, action_dim=2, target="time"))(torch.randn(10, 3) * 100)
    assert v.shape == (10,) and bool(((v >= 0) & (v <= 1)).all())


def test_the_arm_sums_every_rollouts_log_by_source():
    from ilgate.gates.steering import steering_metrics, steering_table

    rows = [
        {
            "steering": {
                "chosen": {"policy": 3, "+x": 1},
                "checked": 3,
                "agreed": 2,
                "predicted_gain": 0.3,
                "realised_gain": 0.1,
                "by_source": {"policy": [2, 2, 0.1, 0.1], "+x": [1, 0, 0.2, 0.0]},
            }
        },
        {
            "steering": {
                "chosen": {"gripper_close": 2},
                "checked": 2,
                "agreed": 0,
                "predicted_gain": 0.4,
                "realised_gain": 0.0,
                "by_source": {"gripper_close": [2, 0, 0.4, 0.0]},
            }
        },
        {"seed": 3},
    ]  # a rollout that logged nothing counts for nothing
    m, d = steering_metrics(rows)
    assert m["steering.decisions"] == 6 and m["steering.policy_chosen_rate"] == pytest.approx(0.5)
    assert m["steering.agreement_rate"] == pytest.approx(2 / 5)
    assert m["steering.optimism"] == pytest.approx((0.7 - 0.1) / 5)
    assert m["steering.agreement_rate.policy"] == 1.0 and m["steering.agreement_rate.gripper_close"] == 0.0
    assert m["steering.optimism.gripper_close"] == pytest.approx(0.2)
    title, header, table = steering_table({"candidate": d, "baseline": None})
    assert [r[1] for r in table] == ["all", "policy", "+x", "gripper_close"]
    assert table[3][2:] == ["2 (33%)", "0/2 (0%)", "+0.200 / +0.000"]
    assert steering_metrics([{"seed": 1}]) == ({}, None)
