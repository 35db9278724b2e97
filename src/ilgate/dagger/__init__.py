"""`ilgate dagger`: DAgger / human-in-the-loop correction rounds in simulation (seed 004 Ch. 5 §2).

Round r starts from checkpoint C_{r-1}, trained on release R_{r-1}:

1. **Rollouts.** C_{r-1} drives robosuite through the chunk executor under its own timing
   contract (``gates.closed_loop.rollout``, the path every closed-loop gate uses), from seeds
   disjoint from every gate's evaluation seeds and from every seed in the release (so from the
   test split's placements too; :func:`dagger_seeds`), under the *train* calibration epochs and
   scenes only. With ``beta`` > 0 the expert's action is executed instead of the policy's on a
   seeded fraction β of the ticks (DAgger's mixture policy).
2. **Labels.** The task's scripted expert labels every visited state (``label_source = query``);
   it follows the state it is shown, re-planning when the task's state-phase rule says someone
   else moved it to another phase (:class:`Labeller`). When the state leaves the bound (its
   nearest-train-frame distance, ``gates.ood.OodScorer``, above ``ood_threshold`` for
   ``request_ticks`` ticks, or a contact force above the card's limit) an intervention is
   requested; ``response_ticks`` later the expert takes authority (the executor purges its
   queue), drives until the state is back inside (``takeover`` frames), and ``recovery_ticks``
   more (``recovery`` frames) before handing back. The three sources and the demonstrations
   (``demo``) stay apart: every frame's ``label_source`` says which it is (004 §2.2).
3. **Aggregate and freeze.** A LeRobotDataset holding R_{r-1}'s episodes unchanged and the new
   ones is written whole or not at all (``sim.writer``) and frozen as a child release of
   R_{r-1}: it inherits the parent's split and every new episode goes to train. A processor is
   frozen for it with C_{r-1}'s processor config.
4. **Retrain** C_r from scratch on R_r with C_{r-1}'s stage, configs, seed and step budget.
5. **Gates**: the gate file's gates, C_r against C_{r-1} as the baseline (matched seeds).
6. **Stop signals** (004 §2.3), reported every round; ``dagger`` stops early, saying why, when
   one fires: takeover p95 above the response budget; policy actions run after an authority
   transition (stale); safety events rising while success rises; new states that do not widen
   coverage (they sit where the data already is: easy recoveries).

Resumable: the run id is a digest of its inputs; ``reports/<dagger_id>/dagger.json`` records
each finished round; a re-run skips them, reuses a round's written dataset, and every later
step (freeze, processor, train, gates) is idempotent on the same inputs. An interrupted round
leaves no half dataset and no half release.

In simulation the takeover latency is the configured detection and response delay, not a
measurement of a person; the hardware number comes from the trial card's rehearsal.
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ilgate.dagger.labels import Intervention, Labeller
from ilgate.dagger.records import (
    POLICY,
    RECOVERY,
    TAKEOVER,
    DaggerOptions,
    PairedGain,
    RoundRecord,
    StopSignals,
)
from ilgate.dagger.report import markdown, plot
from ilgate.dagger.seeds import DAGGER_SEED, check_disjoint, dagger_seeds, evaluation_seed_blocks
from ilgate.errors import DatasetError, IlgateError, UsageError
from ilgate.fsio import atomic_write_bytes, atomic_write_json, atomic_write_text, loads_json
from ilgate.gate_file import GateFile
from ilgate.gates.base import ProgressFactory, no_progress
from ilgate.gates.closed_loop import rollout
from ilgate.gates.config import load_gate_file
from ilgate.gates.ood import OodScorer
from ilgate.gates.runner import RunOutcome, load_inputs, run_gates
from ilgate.gates.timing import TimingOptions, derive_contract
from ilgate.hashing import digest, file_sha256, short_id
from ilgate.parallel import SERIAL, Parallel, WorkerLocal, map_jobs
from ilgate.policies.checkpoint import CheckpointManifest, LoadedPolicy, load_checkpoint, read_manifest
from ilgate.processor import ProcessorConfig, ProcessorManifest, freeze_processor, load_processor
from ilgate.release.frames import read_frames
from ilgate.release.freeze import FreezeOptions, freeze_dataset, load_release
from ilgate.release.manifest import ReleaseManifest
from ilgate.sim import envs
from ilgate.sim.collect import demo_frame
from ilgate.sim.tasks import LABEL_SOURCE_KEY, PHASE_KEY, SCENES, TASKS, Task
from ilgate.sim.writer import DatasetWriter, features
from ilgate.train.loop import train
from ilgate.workspace import Workspace

BETA_STREAM = 0xB7A  # the mixture draws of episode seed s: default_rng([s, BETA_STREAM])
FORMAT = "ilgate.dagger/1"
META = "meta/ilgate_dagger.json"  # the round's rollout facts, inside the dataset (and so the release)


@dataclass
class DaggerOutcome:
    dagger_id: str
    rounds: list[RoundRecord]
    stopped_early: str | None
    report_path: Path

    def payload(self) -> dict[str, Any]:
        return {"dagger_id": self.dagger_id, "rounds": [r.brief() for r in self.rounds],
                "stopped_early": self.stopped_early, "report_path": str(self.report_path)}


# ---- one round ------------------------------------------------------------------------------
@dataclass
class _Rollouts:
    episodes: list[dict[str, Any]]  # per episode: frames (list of frame dicts) and facts
    facts: dict[str, Any]  # hashed: written into the dataset's META
    labelling_s: float
    rollout_s: float


def _task_of(release: ReleaseManifest) -> Task:
    card = release.task_card
    task = TASKS.get(card.task)
    if task is None or not card.env_name or not task.operators:
        raise UsageError(f"dagger needs a simulated task with a scripted expert to label states; the "
                         f"checkpoint's release {release.release_id} is task {card.task!r}, which has none "
                         f"(tasks with an expert: {', '.join(n for n, t in TASKS.items() if t.operators)})")
    return task


def check_labellable(release: ReleaseManifest) -> Task:
    """The task a DAgger round on this release would label, or the usage error why it cannot."""
    task = _task_of(release)
    check_contract(release, task)
    return task


def _train_values(release: ReleaseManifest, key: str, known: Sequence[str]) -> list[str]:
    train = [ep for ep in release.episodes if ep.split == "train"]
    values = {ep.groups[key] for ep in train if key in ep.groups}
    return [v for v in known if v in values]


def _scorer(release: ReleaseManifest, root: Path, keys: list[str], opts: DaggerOptions) -> OodScorer:
    def frames(split: str):
        eps = release.split_episodes(split)
        if not eps:
            return None, None
        d = read_frames(root, keys, eps)
        return np.concatenate([d.columns[k] for k in keys], axis=1), d.row_episode  # (N, D), (N,)

    train_x, train_ep = frames("train")
    held, _ = frames("val")
    st = release.stats.features
    mean = np.concatenate([np.asarray(st[k].mean) for k in keys])
    std = np.concatenate([np.asarray(st[k].std) for k in keys])
    return OodScorer(train_x, train_ep, mean, std, held, opts.max_train_states)


def _rollouts(task: Task, policy: LoadedPolicy, proc: ProcessorManifest, release: ReleaseManifest, root: Path,
              seeds: Sequence[int], opts: DaggerOptions, progress: ProgressFactory, round_: int,
              parallel: Parallel = SERIAL) -> _Rollouts:
    card, m = release.task_card, policy.manifest
    obs_keys = list(proc.observation_keys)  # what the policy sees: what the bound is measured on
    contract = derive_contract(m, release, root, proc.state_key, TimingOptions())
    scorer = _scorer(release, root, obs_keys, opts)
    epochs = _train_values(release, "calibration_epoch", list(card.calibration_bias))
    scenes = _train_values(release, "scene", list(SCENES)) or ["default"]
    operators = _train_values(release, "operator", list(task.operators)) or [task.operators[0]]
    if not epochs:
        raise DatasetError(f"release {release.release_id} has no calibration epoch on its train episodes "
                           "to observe the rollouts under")
    horizon = opts.horizon or card.horizon
    limit = float(card.safety.contact_force_limit) if card.safety else float("inf")
    t0 = time.perf_counter()

    def episode(job: tuple[int, int], local: WorkerLocal) -> tuple[dict[str, Any], float]:
        i, seed = job
        groups = {"operator": operators[i % len(operators)], "calibration_epoch": epochs[i % len(epochs)],
                  "scene": scenes[i % len(scenes)], "object": task.object}
        env = local.get(("dagger", task.name, card.controller, groups["scene"], horizon),
                        lambda: envs.make_env(task, seed, scene=groups["scene"], horizon=horizon,
                                              controller=card.controller))
        labeller = Labeller(task, groups["operator"], card.phases)
        hook = Intervention(scorer, obs_keys, opts, limit,
                            np.random.default_rng([seed, BETA_STREAM]) if opts.beta > 0 else None)
        ep = rollout(
            env,
            policy,
            seed,
            contract,
            task_card=card,
            state_key=proc.state_key,
            epoch=groups["calibration_epoch"],
            expert=labeller,
            authority=hook.authority,
            send=hook.send,
        )
        return _episode_record(ep, hook, labeller, groups, seed, contract.period, limit), labeller.seconds

    with progress(f"dagger round {round_}: rollouts", len(seeds)) as advance:
        done = map_jobs(episode, list(enumerate(seeds)), parallel, advance)
    out = [record for record, _ in done]
    labelling = sum(seconds for _, seconds in done)  # summed over workers: CPU seconds, not wall
    total = time.perf_counter() - t0
    latencies = [t / card.fps for e in out for t in e["latency_ticks"]]
    scores = np.asarray([s for e in out for s in e["scores"]])
    facts = {
        "round": round_, "seeds": list(seeds), "beta": opts.beta, "bound": {
            "ood_threshold": opts.ood_threshold, "reference": scorer.reference_source,
            "request_ticks": opts.request_ticks, "response_ticks": opts.response_ticks,
            "recovery_ticks": opts.recovery_ticks, "contact_force_limit": limit},
        "episodes": [{k: e[k] for k in ("seed", "groups", "success", "ticks", "expert_ticks", "takeovers",
                                        "stale", "contact_events", "syncs", "frames")} for e in out],
        "takeovers": sum(e["takeovers"] for e in out),
        "takeover_latency_p95_s": float(np.percentile(latencies, 95)) if latencies else None,
        "stale_actions_after_transition": sum(e["stale"] for e in out),
        "visited_ood_p50": float(np.percentile(scores, 50)) if len(scores) else None,
        "visited_ood_p95": float(np.percentile(scores, 95)) if len(scores) else None,
        "novel_fraction": float(np.mean(scores > 1.0)) if len(scores) else None,
        "success_assisted": float(np.mean([e["success"] for e in out])),
        "success_unassisted": float(np.mean([e["success"] and not e["expert_ticks"] for e in out])),
    }
    return _Rollouts(episodes=out, facts=facts, labelling_s=labelling, rollout_s=max(0.0, total - labelling))


def _episode_record(ep, hook: Intervention, labeller: Labeller, groups: dict[str, str], seed: int,
                    period: float, limit: float) -> dict[str, Any]:
    frames = []
    for (observed, label, phase), mode, record in zip(hook.labels, hook.modes, ep.records, strict=True):
        result = _Sent(record.sent, record.projection_active)
        frames.append(demo_frame(observed, label, result, phase, 0.0, source=mode))
    counts = {src: sum(1 for m in hook.modes if m == src) for src in (POLICY, TAKEOVER, RECOVERY)}
    return {
        "seed": seed,
        "groups": groups,
        "success": bool(ep.success),
        "init_bin": ep.init_bin,
        "ticks": len(frames),
        "expert_ticks": int(sum(hook.expert_sent)),
        "takeovers": len(hook.transfers),
        "latency_ticks": list(hook.latencies),
        "stale": hook.stale(ep.run.chunks, period),
        "contact_events": int(sum(r.contact_force > limit for r in ep.records)),
        "syncs": labeller.syncs,
        "frames": counts,
        "scores": hook.scores,
        "rows": frames,
    }


@dataclass(frozen=True)
class _Sent:
    """What ``demo_frame`` reads of a step: the sent action and whether the projection changed it."""

    sent_action: np.ndarray
    projection_active: bool


def check_contract(release: ReleaseManifest, task: Task) -> None:
    """The release holds every column the simulator writes, as it writes them (a DAgger round
    appends simulator frames to the release's episodes)."""
    spec = features(envs.task_card(task, release.task_card.controller))
    for key, ft in spec.items():
        have = release.schema_.get(key)
        if have is None or list(have.shape) != list(ft["shape"]) or have.dtype != ft["dtype"]:
            got = "none" if have is None else f"{have.dtype} {list(have.shape)}"
            raise DatasetError(f"release {release.release_id} has {key!r} as {got}, the simulator writes "
                               f"{ft['dtype']} {list(ft['shape'])}: it was collected under another "
                               "observation contract; collect, freeze and train again before DAgger")


def write_round(out: Path, release: ReleaseManifest, root: Path, task: Task, rolled: _Rollouts) -> Path:
    """The aggregated dataset: the parent's episodes as they are, then the round's."""
    check_contract(release, task)
    card = envs.task_card(task, release.task_card.controller)
    spec = features(card)
    ints = {PHASE_KEY, LABEL_SOURCE_KEY}
    parents = sorted(e.episode_index for e in release.episodes)
    data = read_frames(root, list(spec), parents)
    sidecar: dict[str, dict[str, Any]] = {}
    with DatasetWriter(out, card, f"ilgate/{task.name}", task.instruction) as writer:
        for i, ep in enumerate(release.episodes):
            if ep.episode_index != i:
                raise DatasetError(f"release {release.release_id}: episode indices are not 0..N-1; a child "
                                   "release keeps each parent episode under its index")
            cols = data.episode(ep.episode_index)
            for t in range(ep.length):
                writer.add({k: (cols[k][t].astype(np.int64) if k in ints else cols[k][t]) for k in spec})
            writer.end_episode()
            sidecar[str(i)] = {"groups": dict(ep.groups), "seed": ep.seed, "init_bin": ep.init_bin,
                               "success": ep.success, "noise_sigma": ep.noise_sigma,
                               "dagger_round": ep.dagger_round}
        for j, e in enumerate(rolled.episodes):
            for frame in e["rows"]:
                writer.add(frame)
            writer.end_episode()
            sidecar[str(len(release.episodes) + j)] = {
                "groups": e["groups"], "seed": e["seed"], "init_bin": e["init_bin"], "success": e["success"],
                "noise_sigma": 0.0, "dagger_round": rolled.facts["round"]}
        atomic_write_json(writer.staging / META, rolled.facts)
        writer.commit(sidecar)
    return out


def _signals(rolled: _Rollouts, outcome: RunOutcome, opts: DaggerOptions) -> StopSignals:
    sim = next((r for r in outcome.results if r.gate == "simulation"), None)
    m, b = (sim.metrics if sim else {}), ((sim.baseline_metrics or {}) if sim else {})
    f = rolled.facts
    reasons = []
    p95 = f["takeover_latency_p95_s"]
    if p95 is not None and p95 > opts.response_budget_s:
        reasons.append(f"takeover p95 {p95:.3f} s exceeds the response budget {opts.response_budget_s:g} s")
    if f["stale_actions_after_transition"]:
        reasons.append(f"{f['stale_actions_after_transition']} stale policy action(s) ran after an authority "
                       "transition")
    succ, base_succ = m.get("success_rate"), b.get("success_rate")
    ev, base_ev = m.get("contact_force_events"), b.get("contact_force_events")
    if None not in (succ, base_succ, ev, base_ev) and succ > base_succ and ev > base_ev:
        reasons.append(
            f"safety events rise with success (contact-force events {base_ev} -> {ev} while success "
            f"{base_succ:.2f} -> {succ:.2f}): an improvement bought with more hazardous exposure"
        )
    novel = f["novel_fraction"]
    if novel is not None and novel < opts.min_novel_fraction:
        reasons.append(
            f"new states do not widen coverage: {novel:.1%} of visited states lie beyond the held-out "
            f"p95 distance to the train frames (< {opts.min_novel_fraction:.0%})"
        )
    return StopSignals(
        takeovers=f["takeovers"],
        takeover_latency_p95_s=p95,
        response_budget_s=opts.response_budget_s,
        stale_actions_after_transition=f["stale_actions_after_transition"],
        success_rate=succ,
        success_rate_baseline=base_succ,
        safety_events=ev,
        safety_events_baseline=base_ev,
        visited_ood_p50=f["visited_ood_p50"],
        visited_ood_p95=f["visited_ood_p95"],
        novel_fraction=novel,
        reasons=tuple(reasons),
    )


# ---- the run --------------------------------------------------------------------------------
def make_options(rounds: int, episodes: int, beta: float = 0.0, **rest: Any) -> DaggerOptions:
    """DaggerOptions from CLI values; a bad value is a usage error naming it (not a traceback)."""
    if not 0.0 <= beta <= 1.0:
        raise UsageError(f"--beta must be in [0, 1], got {beta}")
    if rounds < 1:
        raise UsageError(f"--rounds must be at least 1, got {rounds}")
    if episodes < 1:
        raise UsageError(f"--episodes must be at least 1, got {episodes}")
    return DaggerOptions(rounds=rounds, episodes=episodes, beta=beta, **rest)


def run_dagger(ws: Workspace, checkpoint: str, opts: DaggerOptions, *, gate_file: Path | None = None,
               progress: bool = True, gate_progress: ProgressFactory = no_progress,
               parallel: Parallel = SERIAL) -> DaggerOutcome:
    """DAgger rounds from ``checkpoint``; see the module docstring."""
    first = read_manifest(ws, checkpoint)  # the weights load only once the task can be labelled
    if first.adopted:
        raise UsageError(f"checkpoint {first.checkpoint_id} was adopted (trained by lerobot-train): DAgger "
                         "retrains each round with ilgate's own rungs, which do not rebuild a lerobot-train "
                         "configuration (not supported yet); run it on a checkpoint `ilgate train` made")
    release, _ = load_release(ws, first.release_id)
    task = check_labellable(release)
    gate_path = Path(gate_file) if gate_file else ws.gate_file
    ladder = load_gate_file(gate_path)
    start = load_checkpoint(ws, first.checkpoint_id)
    inputs = {"format": FORMAT, "checkpoint_id": start.manifest.checkpoint_id,
              "options": opts.model_dump(mode="json"), "gate_file_sha256": file_sha256(gate_path)}
    dagger_id = short_id("dagger", digest(inputs))
    report_dir = ws.reports / dagger_id
    journal = report_dir / "dagger.json"
    done = _read_journal(journal)
    rounds: list[RoundRecord] = []
    current = start
    stopped: str | None = None
    for r in range(1, opts.rounds + 1):
        if r <= len(done):
            rec = done[r - 1]
            current = load_checkpoint(ws, rec.checkpoint_id)
        else:
            rec = _one_round(
                ws, task, current, r, opts, ladder, gate_path, dagger_id, progress, gate_progress, parallel
            )
            done.append(rec)
            _write_journal(journal, report_dir, inputs, dagger_id, done, None)
            current = load_checkpoint(ws, rec.checkpoint_id)
        rounds.append(rec)
        if rec.signals.reasons and r < opts.rounds:
            stopped = f"stopped after round {r} of {opts.rounds}: " + "; ".join(rec.signals.reasons)
            break
    _write_journal(journal, report_dir, inputs, dagger_id, rounds, stopped)
    return DaggerOutcome(dagger_id=dagger_id, rounds=rounds, stopped_early=stopped, report_path=journal)


def _one_round(ws: Workspace, task: Task, current: LoadedPolicy, r: int, opts: DaggerOptions,
               ladder: GateFile, gate_path: Path, dagger_id: str, progress: bool,
               gate_progress: ProgressFactory, parallel: Parallel = SERIAL) -> RoundRecord:
    m: CheckpointManifest = current.manifest
    release, root = load_release(ws, m.release_id)
    old_proc = load_processor(ws, m.processor_id)
    wall: dict[str, float] = {}
    seeds = dagger_seeds(release, ladder, r, opts.episodes, gate_episodes=opts.gate_episodes,
                         headroom=opts.rounds * opts.episodes)
    folder = ws.scratch() / "dagger" / f"{dagger_id}-round{r}"
    if (folder / META).is_file():  # written whole by an interrupted run: the same rollouts again
        facts = loads_json((folder / META).read_bytes())
        rolled = _Rollouts(episodes=[], facts=facts, labelling_s=0.0, rollout_s=0.0)
        wall.update(rollout=0.0, labelling=0.0, write=0.0)
    else:
        shutil.rmtree(folder, ignore_errors=True)
        rolled = _rollouts(task, current, old_proc, release, root, seeds, opts, gate_progress, r, parallel)
        wall.update(rollout=rolled.rollout_s, labelling=rolled.labelling_s)
        t0 = time.perf_counter()
        write_round(folder, release, root, task, rolled)
        wall["write"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    child = freeze_dataset(ws, folder, FreezeOptions(parent=release.release_id, inherit_split=True))
    proc = freeze_processor(ws, child.release_id, ProcessorConfig(
        observation_keys=list(old_proc.observation_keys),
        normalization={k: v for k, v in old_proc.normalization.items()},
        golden_chunk_size=old_proc.golden.chunk_size))
    wall["freeze"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    # DAgger's rule retrains from scratch on the aggregate; --finetune starts from the previous
    # round's weights instead (same stage, network and budget).
    man = train(
        ws,
        m.stage,
        child.release_id,
        proc.processor_id,
        {"policy": dict(m.policy_config), "train": dict(m.train_config)},
        seed=m.seed,
        progress=progress,
        init_from=m.checkpoint_id if opts.finetune else None,
    )
    wall["train"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    outcome = run_gates(load_inputs(ws, man.checkpoint_id, baseline=m.checkpoint_id, gate_file=gate_path),
                        episodes=opts.gate_episodes, keep_going=True, progress=gate_progress, record=False,
                        parallel=parallel)
    wall["gates"] = time.perf_counter() - t0
    sim = next((x for x in outcome.results if x.gate == "simulation"), None)
    facts = rolled.facts
    frames = {src: sum(e["frames"][src] for e in facts["episodes"]) for src in (POLICY, TAKEOVER, RECOVERY)}
    rec = RoundRecord(
        round=r,
        parent_release_id=release.release_id,
        release_id=child.release_id,
        processor_id=proc.processor_id,
        checkpoint_id=man.checkpoint_id,
        run_id=outcome.run_id,
        decision=outcome.decision,
        success_rate=sim.metrics.get("success_rate") if sim else None,
        ci_low=sim.metrics.get("success_rate.ci_low") if sim else None,
        seeds=tuple(facts["seeds"]),
        frames=frames,
        rollout_success_assisted=facts["success_assisted"],
        rollout_success_unassisted=facts["success_unassisted"],
        signals=_signals(rolled, outcome, opts),
        gain=_gain(sim),
        wall_s=wall,
        episodes=_episodes(sim),
    )
    shutil.rmtree(folder, ignore_errors=True)  # the release holds the data now
    return rec


def _episodes(sim) -> int | None:
    n = sim.metrics.get("episodes") if sim else None
    return int(n) if isinstance(n, (int, float)) else None


def _gain(sim) -> PairedGain | None:
    """The success_rate change bound's paired test, when the simulation gate evaluated one."""
    for t in (sim.thresholds if sim else ()):
        if t.metric == "success_rate" and t.kind == "change" and t.gain is not None:
            return PairedGain(gain=t.gain, gain_lower=t.gain_lower, p_value=t.p_value, pairs=t.pairs)
    return None


def _read_journal(path: Path) -> list[RoundRecord]:
    if not path.is_file():
        return []
    try:
        data = loads_json(path.read_bytes())
        return [RoundRecord.model_validate(r) for r in data.get("rounds", [])]
    except (ValueError, TypeError) as exc:
        raise IlgateError(f"{path}: not a DAgger journal ({exc}); remove it to start the run over") from exc


def _write_journal(path: Path, report_dir: Path, inputs: dict, dagger_id: str, rounds: list[RoundRecord],
                   stopped: str | None) -> None:
    atomic_write_json(
        path,
        {
            "dagger_id": dagger_id,
            **inputs,
            "rounds": [r.model_dump(mode="json") for r in rounds],
            "stopped_early": stopped,
        },
    )
    atomic_write_text(report_dir / "dagger.md", markdown(dagger_id, inputs, rounds, stopped))
    atomic_write_bytes(report_dir / "dagger.png", plot(inputs["checkpoint_id"], rounds))


__all__ = [
    "DAGGER_SEED",
    "DaggerOptions",
    "DaggerOutcome",
    "Intervention",
    "Labeller",
    "PairedGain",
    "RoundRecord",
    "StopSignals",
    "check_contract",
    "check_disjoint",
    "check_labellable",
    "dagger_seeds",
    "evaluation_seed_blocks",
    "make_options",
    "run_dagger",
    "write_round",
]
