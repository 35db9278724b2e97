"""Perturbations of a policy, applied at inference: what the gates must reject.

Each perturbation wraps a loaded policy (anything with ``manifest``, ``reset``, ``predict_chunk``
and ``select_action``: a ``LoadedPolicy``, or a test's expert-backed policy) and changes what it
is given or what it returns, the way a real fault would, without touching its weights or the
gates. One, inference slower than the deadline, is not in the policy at all: latency lives in the
runner's fault profile (STYLE: latency is simulated in the runner, never inside the policy), so it
changes the gate file's latencies instead (``gate_options``: keyed by the Options model they change).

``OWNER`` is the fixed table of which gate each perturbation is meant to trip (seed 004 §5.2:
offline asks whether tensors and targets mean what they should, sequence_replay whether chunks
are continuous and on time, simulation whether the policy closes the loop, delay_drop whether
the client/server contract holds, shadow whether proposals are plausible on deployment states).
``gate efficacy`` reports, beside it, every gate that rejected the perturbed policy.

Stateless perturbations are functions of the observation (a per-observation seed for noise and
for the chunk offset), so a chunk is the same whichever gate, tick or call order asks for it;
only the frozen action keeps state, by design, and clears it on ``reset`` like the policy does.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from ilgate.gate_file import OptionUpdates
from ilgate.gates.base import Gate
from ilgate.gates.delay_drop import DelayDropGate
from ilgate.gates.offline import OfflineGate
from ilgate.gates.sequence_replay import SequenceReplayGate
from ilgate.gates.shadow import ShadowGate
from ilgate.gates.simulation import SimulationGate
from ilgate.gates.steering import steered_policy
from ilgate.gates.timing import GRIPPER, POSE
from ilgate.policies.checkpoint import LoadedPolicy
from ilgate.processor import ProcessorManifest, normalize, unnormalize
from ilgate.release.frames import read_frames
from ilgate.release.manifest import FeatureStats, ReleaseManifest

History = Sequence[dict[str, np.ndarray]]

# Perturbation family -> the gate that owns that failure (the one meant to reject it).
OWNER: dict[str, type[Gate]] = {
    "wrong_split_stats": OfflineGate,
    "permuted_actions": OfflineGate,
    "gripper_flipped": OfflineGate,
    "obs_noise": OfflineGate,
    "delayed_actions": SequenceReplayGate,
    "discontinuous_chunks": SequenceReplayGate,
    "frozen_action": SimulationGate,
    "slow_inference": DelayDropGate,
    "untrained_tail": DelayDropGate,
    "scaled_actions": ShadowGate,
    "sporadic_glitch": ShadowGate,
    # Cameras (only for checkpoints that read one): a dead or swapped camera makes the test
    # frames' actions wrong (offline); a lighting change is met in the closed loop (simulation).
    "camera_blackout": OfflineGate,
    "cameras_swapped": OfflineGate,
    "camera_brightness": SimulationGate,
    # Steered checkpoints only (seed 002): a corrupted part makes steering choose badly, which the
    # closed loop meets (the parts' offline scores report it too, but bound nothing by default).
    "world_model_scrambled": SimulationGate,
    "value_inverted": SimulationGate,
}
# Graded families: severities tried in ascending order; the run stops at the first its owner
# catches (the smallest severity caught). Delay in control ticks, noise in train-std units.
DELAY_TICKS = (1, 2, 3, 5, 8)
NOISE_STD = (0.1, 0.25, 0.5, 1.0, 2.0)
DISCONTINUITY = 0.25  # per-chunk pose offset (normalised OSC): boundaries jump by 0 or 2x this
SCALE = 2.5  # pose actions in the wrong units: beyond the executor's action bound for |a| > 0.6
# A sporadic bad chunk: this fraction of chunks (drawn from the observation) carries a pose offset
# of GLITCH per dimension on every row, so the H_e ticks it runs diverge from any sane driver.
GLITCH, GLITCH_RATE = 0.4, 0.25


class Wrapped:
    """A policy with something changed on the way in (``observe``) or out (``chunk``)."""

    def __init__(self, inner: Any):
        self.inner = inner
        self.manifest = inner.manifest

    def reset(self) -> None:
        self.inner.reset()

    def observe(self, history: History) -> list[dict[str, np.ndarray]]:
        return list(history)

    def chunk(self, actions: np.ndarray, history: History) -> np.ndarray:
        return actions

    def predict_chunk(self, history: History) -> np.ndarray:
        actions = np.array(self.inner.predict_chunk(self.observe(history)), dtype=np.float64)  # (K, A)
        return self.chunk(actions, history)

    def select_action(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        return self.predict_chunk([obs])[0]

    # A conditioned checkpoint keeps its instruction through a perturbation: the simulation gate's
    # steerability tells the perturbed policy each label, as it tells the clean one.
    @property
    def conditioned(self) -> bool:
        return bool(getattr(self.inner, "conditioned", False))

    def labels(self) -> tuple[str, ...]:
        return self.inner.labels()

    def label_group(self) -> str | None:
        return self.inner.label_group()

    def instruction_source(self) -> str | None:
        return self.inner.instruction_source()

    def instructed(self, instruction: Any) -> Wrapped:
        twin = copy.copy(self)  # the same perturbation (and its state) around the instructed policy
        twin.inner = self.inner.instructed(instruction)
        return twin

    def normalization(self) -> dict[str, dict[str, np.ndarray]] | None:
        """What the wrapped checkpoint normalises with: a perturbation after the processors
        changes nothing there."""
        inner = getattr(self.inner, "normalization", None)
        return inner() if callable(inner) else None

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.inner!r})"


def _seed(obs: dict[str, np.ndarray], salt: int) -> np.random.Generator:
    """A generator seeded by the observation's bytes: the same observation, the same draw."""
    words = [salt] + [int(w) for k in sorted(obs)
                      for w in np.frombuffer(np.ascontiguousarray(obs[k], dtype=np.float64).tobytes(),
                                             dtype=np.uint32)]
    return np.random.default_rng(np.random.SeedSequence(words))


class WrongSplitStats(Wrapped):
    """Normalised with statistics of every episode (val and test included) instead of the train
    split's: observations in, actions out, in the processor's own modes."""

    def __init__(self, inner: Any, train: ProcessorManifest, wrong: ProcessorManifest):
        super().__init__(inner)
        self.train, self.wrong = train, wrong

    def observe(self, history: History) -> list[dict[str, np.ndarray]]:
        # The network sees (x - mean_all) / std_all where it expects (x - mean_train) / std_train.
        return [{k: (unnormalize(self.train, k, normalize(self.wrong, k, v)) if k in self.wrong.stats else v)
                 for k, v in obs.items()} for obs in history]

    def chunk(self, actions: np.ndarray, history: History) -> np.ndarray:
        key = self.train.action_key
        return unnormalize(self.wrong, key, normalize(self.train, key, actions)).astype(np.float64)

    def normalization(self) -> dict[str, dict[str, np.ndarray]]:
        # What a checkpoint built with these statistics carries in its processor files, and so
        # what its deployed path reports.
        return {
            k: {"mean": np.asarray(st.mean, dtype=np.float64), "std": np.asarray(st.std, dtype=np.float64)}
            for k, st in self.wrong.stats.items()
        }


class SporadicGlitch(Wrapped):
    """Now and then a whole chunk is wrong (a numerical fault, a corrupted message): GLITCH_RATE of
    the chunks, chosen by the observation they answer, carry a pose offset of +/-GLITCH per
    dimension. Each is a few ticks of divergence a supervisor would have to take over for."""

    def chunk(self, actions: np.ndarray, history: History) -> np.ndarray:
        rng = _seed(history[-1], 0x61)
        if rng.random() >= GLITCH_RATE:
            return actions
        out = actions.copy()
        out[:, POSE] += GLITCH * rng.choice([-1.0, 1.0], size=POSE.stop - POSE.start)
        return out


class PermutedActions(Wrapped):
    """Action dimensions in the wrong order: x -> y -> z -> x, and the rotations likewise."""

    ORDER = (1, 2, 0, 4, 5, 3)

    def chunk(self, actions: np.ndarray, history: History) -> np.ndarray:
        out = actions.copy()
        out[:, POSE] = actions[:, list(self.ORDER)]
        return out


class GripperFlipped(Wrapped):
    """The gripper command's sign inverted (open is closed)."""

    def chunk(self, actions: np.ndarray, history: History) -> np.ndarray:
        out = actions.copy()
        out[:, GRIPPER] = -actions[:, GRIPPER]
        return out


class ScaledActions(Wrapped):
    """Pose actions in the wrong units (x ``factor``); the gripper stays binary."""

    def __init__(self, inner: Any, factor: float = SCALE):
        super().__init__(inner)
        self.factor = factor

    def chunk(self, actions: np.ndarray, history: History) -> np.ndarray:
        out = actions.copy()
        out[:, POSE] = actions[:, POSE] * self.factor
        return out


class DelayedActions(Wrapped):
    """Each row ``k`` ticks late: row j holds what row j - k held (the first k repeat row 0), as when
    the actions are time-stamped k ticks early."""

    def __init__(self, inner: Any, ticks: int):
        super().__init__(inner)
        self.ticks = ticks

    def chunk(self, actions: np.ndarray, history: History) -> np.ndarray:
        idx = np.maximum(np.arange(len(actions)) - self.ticks, 0)  # (K,)
        return actions[idx]


class UntrainedTail(Wrapped):
    """Rows past the executed horizon H_e carry no motion (a head whose tail was never trained):
    the fault-free profile runs rows 0..H_e-1 only and cannot tell; under latency the executor
    runs the tail, which is what the contract counts on to absorb it."""

    def chunk(self, actions: np.ndarray, history: History) -> np.ndarray:
        out = actions.copy()
        out[self.manifest.n_action_steps:, POSE] = 0.0
        return out


class DiscontinuousChunks(Wrapped):
    """Every chunk shifted by ±``offset`` on the pose part, the sign drawn per observation: smooth
    within a chunk, a jump of 2 x offset at half the boundaries."""

    def __init__(self, inner: Any, offset: float = DISCONTINUITY):
        super().__init__(inner)
        self.offset = offset

    def chunk(self, actions: np.ndarray, history: History) -> np.ndarray:
        sign = 1.0 if _seed(history[-1], 0xC4).integers(2) else -1.0
        out = actions.copy()
        out[:, POSE] += sign * self.offset
        return out


class FrozenAction(Wrapped):
    """The first action after a reset, returned for every row of every chunk (a hung server
    answering from its cache)."""

    def __init__(self, inner: Any):
        super().__init__(inner)
        self.frozen: np.ndarray | None = None

    def reset(self) -> None:
        super().reset()
        self.frozen = None

    def chunk(self, actions: np.ndarray, history: History) -> np.ndarray:
        if self.frozen is None:
            self.frozen = actions[0].copy()  # (A,)
        return np.tile(self.frozen, (len(actions), 1))


class ObservationNoise(Wrapped):
    """Gaussian noise of ``sigma`` train standard deviations on every normalised observation
    feature: states pushed off the data's manifold."""

    def __init__(self, inner: Any, sigma: float, std: dict[str, np.ndarray]):
        super().__init__(inner)
        self.sigma, self.std = sigma, std

    def observe(self, history: History) -> list[dict[str, np.ndarray]]:
        out = []
        for obs in history:
            rng = _seed(obs, 0x0B5)
            out.append(
                {
                    k: (
                        np.asarray(v, np.float64)
                        + self.sigma * self.std[k] * rng.standard_normal(np.shape(v))
                        if k in self.std
                        else v
                    )
                    for k, v in obs.items()
                }
            )
        return out


class CameraBlackout(Wrapped):
    """One camera delivers black frames (a covered lens, a dead cable); the state is untouched."""

    def __init__(self, inner: Any, key: str):
        super().__init__(inner)
        self.key = key

    def observe(self, history: History) -> list[dict[str, np.ndarray]]:
        return [{**o, self.key: np.zeros_like(o[self.key])} for o in history]


class CamerasSwapped(Wrapped):
    """Every camera's frame arrives under the next camera's name (drivers enumerated in another order)."""

    def __init__(self, inner: Any, keys: Sequence[str]):
        super().__init__(inner)
        self.keys = list(keys)

    def observe(self, history: History) -> list[dict[str, np.ndarray]]:
        n = len(self.keys)
        return [{**o, **{k: o[self.keys[(i + 1) % n]] for i, k in enumerate(self.keys)}} for o in history]


class CameraBrightness(Wrapped):
    """Every camera's pixels shifted by ``shift`` of full scale (a lighting change), clipped."""

    def __init__(self, inner: Any, keys: Sequence[str], shift: float):
        super().__init__(inner)
        self.keys, self.shift = list(keys), float(shift)

    def observe(self, history: History) -> list[dict[str, np.ndarray]]:
        d = int(round(self.shift * 255))
        return [{**o, **{k: np.clip(o[k].astype(np.int16) + d, 0, 255).astype(np.uint8) for k in self.keys}}
                for o in history]


BRIGHTNESS = (0.1, 0.2, 0.35, 0.5)  # fraction of full scale added to every pixel
CAMERA_FAMILIES = frozenset({"camera_blackout", "cameras_swapped", "camera_brightness"})
STEERING_FAMILIES = frozenset({"world_model_scrambled", "value_inverted"})  # steered checkpoints only


def camera_families(proc: ProcessorManifest) -> tuple[Family, ...]:
    """The camera perturbations for a processor that reads cameras (none otherwise)."""
    keys = list(proc.image_keys)
    if not keys:
        return ()
    shapes = {tuple(proc.image_stats[k].shape) for k in keys}
    out = [Family("camera_blackout", (Perturbation(
        "camera_blackout", "camera_blackout", f"camera {keys[0]} delivers black frames",
        lambda p: CameraBlackout(p, keys[0])),))]
    if len(keys) > 1 and len(shapes) == 1:
        out.append(Family("cameras_swapped", (Perturbation(
            "cameras_swapped", "cameras_swapped", f"cameras {', '.join(keys)} arrive rotated by one",
            lambda p: CamerasSwapped(p, keys)),)))
    out.append(Family("camera_brightness", tuple(
        Perturbation(f"camera_brightness.b{b:g}", "camera_brightness",
                     f"every camera's pixels +{b:g} of full scale (lighting)",
                     (lambda p, b=b: CameraBrightness(p, keys, b)), severity=b)
        for b in BRIGHTNESS)))
    return tuple(out)


class ScrambledWorld:
    """A world model whose imagined outcomes reach the wrong candidates (the batch rotated by one)."""

    def __init__(self, world: Any):
        self.world = world

    def __getattr__(self, name: str) -> Any:
        return getattr(self.world, name)

    def imagine(self, obs: Any, actions: Any) -> Any:
        return torch.roll(self.world.imagine(obs, actions), 1, dims=0)


class InvertedValue:
    """A value model that scores progress backwards (1 - V): steering then picks the least progress."""

    def __init__(self, value: Any):
        self.value = value

    def __getattr__(self, name: str) -> Any:
        return getattr(self.value, name)

    def score(self, obs: Any) -> Any:
        return 1.0 - self.value.score(obs)


def _with_part(policy: Any, **parts: Any) -> LoadedPolicy:
    """The steered checkpoint ``policy`` with a part replaced (its weights and folder untouched)."""
    return LoadedPolicy(policy.manifest, policy.folder, policy.policy.with_parts(**parts))


def steering_families(candidate: Any) -> tuple[Family, ...]:
    """The perturbations of a steered checkpoint's world model and value model (none otherwise)."""
    steered = steered_policy(candidate)
    if steered is None:
        return ()
    world, value = steered.world, steered.value
    return (
        Family("world_model_scrambled", (Perturbation(
            "world_model_scrambled", "world_model_scrambled",
            "the world model's imagined outcomes given to the wrong candidates (rotated by one)",
            lambda p: _with_part(p, world=ScrambledWorld(world))),)),
        Family("value_inverted", (Perturbation(
            "value_inverted", "value_inverted", "the value model's progress inverted (1 - V)",
            lambda p: _with_part(p, value=InvertedValue(value))),)),
    )


# ---- the set of perturbations a run tries ----------------------------------------------------
@dataclass(frozen=True)
class Perturbation:
    name: str  # e.g. "delayed_actions.k3"
    family: str  # a key of OWNER
    what: str  # one line for the table
    wrap: Callable[[Any], Any]  # policy -> perturbed policy
    severity: float | None = None  # graded families: ticks or train-std units
    # Options model -> option updates applied to the gate file (the slow inference's latencies)
    gate_options: OptionUpdates | None = None

    @property
    def owner(self) -> str:
        """The name of the gate meant to reject it."""
        return OWNER[self.family].name


@dataclass(frozen=True)
class Family:
    """Perturbations of one family, in the order they are tried (one, or graded by severity)."""

    name: str
    levels: tuple[Perturbation, ...] = field(default_factory=tuple)

    @property
    def graded(self) -> bool:
        return len(self.levels) > 1


def all_split_stats(release: ReleaseManifest, release_path, proc: ProcessorManifest) -> ProcessorManifest:
    """The processor as it would be had its statistics been fitted on every episode (the leak)."""
    keys = [k for k in proc.stats]
    data = read_frames(release_path, keys, [ep.episode_index for ep in release.episodes])
    stats = {}
    for k in keys:
        x = data.columns[k].astype(np.float64)  # (N, D)
        stats[k] = FeatureStats(
            mean=x.mean(0).tolist(),
            std=np.maximum(x.std(0), release.stats.std_floor).tolist(),
            min=x.min(0).tolist(),
            max=x.max(0).tolist(),
            q01=np.percentile(x, 1, axis=0).tolist(),
            q99=np.percentile(x, 99, axis=0).tolist(),
            count=int(len(x)),
        )
    return proc.model_copy(update={"stats": stats})


def families(release: ReleaseManifest, release_path, proc: ProcessorManifest,
             slow_latency: OptionUpdates, candidate: Any = None) -> tuple[Family, ...]:
    """Every perturbation ``gate efficacy`` runs, by family, in the table's order.

    slow_latency: the gate-option updates that make every profile with a latency run with
    inference slower than the deadline (``efficacy.run.slow_inference_options``).
    """
    wrong = all_split_stats(release, release_path, proc)
    std = {
        k: np.asarray(proc.stats[k].std, dtype=np.float64) for k in proc.observation_keys if k in proc.stats
    }

    def one(family: str, what: str, wrap, **kw) -> Family:
        return Family(family, (Perturbation(family, family, what, wrap, **kw),))

    return (
        one(
            "wrong_split_stats",
            "normalised with every episode's statistics, not the train split's",
            lambda p: WrongSplitStats(p, proc, wrong),
        ),
        one(
            "permuted_actions", "action dimensions permuted (x->y->z->x, rotations likewise)", PermutedActions
        ),
        one("gripper_flipped", "gripper command sign flipped", GripperFlipped),
        one("scaled_actions", f"pose actions x{SCALE:g} (wrong units)", ScaledActions),
        one(
            "sporadic_glitch",
            f"{GLITCH_RATE:.0%} of chunks offset by +/-{GLITCH:g} per pose dimension (a sporadic bad chunk)",
            SporadicGlitch,
        ),
        Family(
            "delayed_actions",
            tuple(
                Perturbation(
                    f"delayed_actions.k{k}",
                    "delayed_actions",
                    f"every action {k} tick(s) late",
                    (lambda p, k=k: DelayedActions(p, k)),
                    severity=k,
                )
                for k in DELAY_TICKS
            ),
        ),
        one(
            "discontinuous_chunks",
            f"each chunk offset by +/-{DISCONTINUITY:g} (pose): jumps at boundaries",
            DiscontinuousChunks,
        ),
        one("frozen_action", "the first action after reset repeated for ever", FrozenAction),
        one(
            "slow_inference",
            "inference one tick slower than the deadline (every closed-loop profile)",
            lambda p: p,
            gate_options=slow_latency,
        ),
        one("untrained_tail", "chunk rows past H_e carry no motion (latency runs them)", UntrainedTail),
        Family(
            "obs_noise",
            tuple(
                Perturbation(
                    f"obs_noise.s{s:g}",
                    "obs_noise",
                    f"observation noise, {s:g} train std",
                    (lambda p, s=s: ObservationNoise(p, s, std)),
                    severity=s,
                )
                for s in NOISE_STD
            ),
        ),
        *camera_families(proc),
        *steering_families(candidate),
    )
