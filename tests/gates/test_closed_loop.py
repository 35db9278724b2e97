"""The one rollout path: the simulation gate is delay_drop's nominal profile, through the chunk
executor, with a state allowance derived from the train split."""

from __future__ import annotations

import numpy as np
import pytest

from ilgate.gates import GATES
from ilgate.gates.closed_loop import REASONS, Episode, rollout
from ilgate.gates.timing import derive_contract, keys, state_scale, timing_contract
from ilgate.release.frames import read_frames
from ilgate.runtime import FaultProfile, RejectReason
from ilgate.sim import envs
from ilgate.sim.tasks import get_task

from .fakes import fake_manifest
from .timing_world import context, world

pytestmark = pytest.mark.sim
SEED, EPISODES, HORIZON = 4_000_000, 2, 40
COMMON = f"seed = {SEED}\nepisodes = {EPISODES}\nhorizon = {HORIZON}"


@pytest.fixture(scope="module")
def both():
    sim = GATES["simulation"].measure(context("simulation", COMMON))
    dd = GATES["delay_drop"].measure(context(
        "delay_drop", COMMON + "\nlatency_steps = [0]\ndrop_rates = [0.0]\nmeasure_latency = false"))
    return sim, dd


def test_nominal_delay_drop_profile_and_simulation_give_the_same_episodes(both):
    sim, dd = both
    seeds = list(sim.result.details["seeds"])
    assert seeds == dd.result.details["seeds"]  # the same held-out seeds
    nominal = dd.result.details["profiles"]["lat0_drop00"]["per_episode"]
    cand = [(e.seed, e.success) for e in sim.summary.episodes]
    assert cand == [(e["seed"], e["success"]) for e in nominal]
    # Not only the outcome: the same ticks, underruns and executor decisions on every episode.
    m, d = sim.result.metrics, dd.result.metrics
    assert m["steps"] == sum(e["ticks"] for e in nominal)
    assert m["underrun_rate"] == d["underrun_rate.lat0_drop00"]
    for reason in REASONS:
        assert m[f"rejections.{reason}"] == d[f"rejections.{reason}.lat0_drop00"], reason
    assert m["replans"] == d["replans.lat0_drop00"]


class ExpertChunks:
    """A chunked "policy" that succeeds: the scripted expert's action on the true state, held for
    the chunk's K rows. It reads the simulator the gate made (``make_env`` is wrapped)."""

    def __init__(self, manifest, envs_made):
        self.manifest, self.envs_made, self.expert = manifest, envs_made, None

    def reset(self):
        self.expert = None

    def predict_chunk(self, history):
        env = self.envs_made[-1]
        if self.expert is None:
            self.expert = get_task("lift").make_expert("direct")
            self.expert.reset(env)
        return np.tile(self.expert.act(env)[0], (self.manifest.chunk_size, 1))  # (K, 7)


def test_the_same_successes_and_failures_with_a_policy_that_succeeds(monkeypatch):
    made = []
    real = envs.make_env
    monkeypatch.setattr(envs, "make_env", lambda *a, **kw: made.append(real(*a, **kw)) or made[-1])
    policy = ExpertChunks(fake_manifest("ckpt-expert", stage="chunked", chunk_size=4, n_action_steps=2), made)
    grid = "\nlatency_steps = [0]\ndrop_rates = [0.0]\nmeasure_latency = false"
    opts = f"seed = {SEED}\nepisodes = 3\nhorizon = 120"
    sim = GATES["simulation"].measure(context("simulation", opts, candidate=policy))
    dd = GATES["delay_drop"].measure(context("delay_drop", opts + grid, candidate=policy))
    outcomes = [(e.seed, e.success) for e in sim.summary.episodes]
    assert any(ok for _, ok in outcomes)  # not a comparison of failures only
    assert outcomes == [
        (e["seed"], e["success"]) for e in dd.result.details["profiles"]["lat0_drop00"]["per_episode"]
    ]
    assert sim.result.metrics["steps"] == dd.result.metrics["ticks_checked"]
    assert sim.result.metrics["underrun_rate"] == dd.result.metrics["underrun_rate.lat0_drop00"] == 0


def test_nominal_profile_never_runs_dry_and_refuses_only_on_phase_changes(both):
    for m, suffix in ((both[0].result.metrics, ""), (both[1].result.metrics, ".lat0_drop00")):
        assert m[f"underrun_rate{suffix}"] == 0
        refused = {r: m[f"rejections.{r}{suffix}"] for r in REASONS if m[f"rejections.{r}{suffix}"]}
        assert set(refused) <= {str(RejectReason.PHASE_CHANGED)}, refused
        assert m[f"invariant_violations{suffix}"] == 0


def test_failed_rollouts_are_tabled_by_the_furthest_phase(both):
    r = both[0].result
    phases = r.details["phases"]
    assert phases == list(world().release.task_card.phases)
    failed = r.metrics["episodes"] - r.metrics["successes"]
    assert sum(r.metrics[f"failed_in.{p}"] for p in phases) == failed
    assert r.details["failed_in"]["candidate"] == {p: r.metrics[f"failed_in.{p}"] for p in phases}
    table = GATES["simulation"].tables(r.model_dump(mode="json"))
    assert table[0][1] == ["phase reached", "candidate failed"] and [row[0] for row in table[0][2]] == phases


def test_furthest_phase_is_in_task_order():
    ep = Episode(seed=0, epoch=None, init_bin="", run=None, records=[],
                 phases=["acquire", "grasp", "transport", "grasp", "acquire"])
    assert ep.furthest_phase(["acquire", "grasp", "transport"]) == "transport"
    assert Episode(seed=0, epoch=None, init_bin="", run=None, records=[],
                   phases=["acquire"]).furthest_phase(["acquire", "grasp"]) == "acquire"


def test_state_step_is_the_train_splits_p99_per_frame_change():
    ctx = context("simulation", COMMON)
    c = timing_contract(ctx, ctx.options)
    w = world()
    state_key = keys(ctx)[0]
    data = read_frames(w.release_path, [state_key], w.release.split_episodes("train"))
    x = data.columns[state_key].astype(np.float64) / np.asarray(state_scale(w.release, state_key))
    steps = [
        np.linalg.norm(np.diff(x[s : s + n], axis=0), axis=1)
        for s, n in zip(data.starts, data.lengths, strict=True)
    ]
    p99 = float(np.percentile(np.concatenate(steps), 99))
    assert c.executor.state_step == pytest.approx(p99) and c.motion.p99 == pytest.approx(p99)
    rec = c.record()
    assert rec["state_step"] == pytest.approx(p99) and rec["state_step_source"].startswith("train split")
    assert rec["state_threshold_at_max_age"] == pytest.approx(1.0 + c.max_age_steps * p99)
    # An explicit allowance, or none, is taken as given.
    fixed = derive_contract(w.chunked.manifest, w.release, w.release_path, state_key,
                            ctx.options.model_copy(update={"state_step": 0.0}))
    assert fixed.executor.state_step == 0.0 and fixed.record()["state_step_source"] == "gate file"


def test_without_the_allowance_the_robot_moving_along_its_chunk_is_refused():
    # The fixed threshold of before, made tight: the policy's own motion trips it, the derived
    # allowance does not (and a replan keeps the executor from running dry either way).
    w = world()
    ctx = context("simulation", COMMON)
    state_key = keys(ctx)[0]
    card = w.release.task_card
    env = envs.make_env(card.task, SEED, horizon=HORIZON)
    try:
        runs = {}
        for name, update in (("fixed", {"state_step": 0.0, "state_threshold": 0.05}),
                             ("derived", {"state_threshold": 0.05})):
            c = derive_contract(w.chunked.manifest, w.release, w.release_path, state_key,
                                ctx.options.model_copy(update=update))
            runs[name] = rollout(env, w.chunked, SEED, c, task_card=card, state_key=state_key, epoch=None)
    finally:
        env.close()
    assert runs["fixed"].rejections()["state_diverged"] > runs["derived"].rejections()["state_diverged"]
    assert runs["derived"].run.metrics.underrun_ticks == 0 and runs["fixed"].replans > 0


def test_rollout_hooks_take_over_and_send_another_action():
    w = world()
    ctx = context("simulation", COMMON)
    state_key = keys(ctx)[0]
    card = w.release.task_card
    c = timing_contract(ctx, ctx.options)
    env = envs.make_env(card.task, SEED, horizon=12)
    sent: list[np.ndarray] = []

    def send(tick, current, executed, plant):
        sent.append(np.zeros(7))
        return sent[-1]

    try:
        ep = rollout(env, w.chunked, SEED, c, task_card=card, state_key=state_key, epoch=None,
                     authority=lambda tick, current, plant: "operator" if 4 <= tick < 8 else "autonomous",
                     send=send, profile=FaultProfile(control_hz=c.control_hz, request_every=c.request_every))
    finally:
        env.close()
    m = ep.run.metrics
    assert ep.ticks == 12 and len(sent) == 12 and m.withheld_ticks == 4 and m.purges == 2
    assert all(
        np.array_equal(r.proposal, np.zeros(7)) for r in ep.records
    )  # what send returned reached the plant
    assert not ep.run.violations
