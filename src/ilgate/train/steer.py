"""`ilgate steer`: a base checkpoint, a world model and a value model become one steered checkpoint.

The steered checkpoint is a checkpoint like any other (format /3, stage ``steer``): its folder
holds copies of the three parts' folders (``base/``, ``world_model/``, ``value/``) and their
manifests (``parts.json``), so every weight is hashed into its files and its id, and loading
re-checks each part against its own digest (:func:`ilgate.policies.checkpoint.part_manifests`).
Its policy config is the :class:`~ilgate.policies.steered.SteeringConfig` (the parts by id and
digest, K_policy, the sampler, T, the primitives in raw units); its timing contract is the base's
(steering chooses between chunks of the base's K, executed H_e at a time). Nothing is trained:
``steps`` is 0 and the curves are empty.

Refused before anything is written (ConfigError, exit 1; UsageError, exit 2): parts trained on
another release or processor, a world model or value model that is not one, an action or
observation layout that differs, T beyond the world model's horizon or the base's chunk, K < 1,
and a candidate set with nothing to choose between (a base that cannot sample, K > 1 and no
``noise_scale``; K = 1 with no primitives).
"""

from __future__ import annotations

import platform
import resource
import shutil
import time
import uuid
from typing import Literal

import numpy as np

import ilgate
from ilgate.errors import ConfigError, UsageError
from ilgate.fsio import atomic_write_json
from ilgate.gates.timing import action_space, motion_dims
from ilgate.policies import PARTS, REGISTRY, STEERED
from ilgate.policies.checkpoint import (
    FORMAT,
    PART_ROLES,
    PARTS_FILE,
    CheckpointManifest,
    Curve,
    Curves,
    Measurements,
    load_checkpoint,
    publish_checkpoint,
    read_manifest,
    verify_folder,
)
from ilgate.policies.lerobot_common import quiet_stdout
from ilgate.policies.steered import PartRef, Primitive, SteeringConfig
from ilgate.processor import load_processor
from ilgate.provenance import code_commit, code_digest, dependencies, lock_digest
from ilgate.release.freeze import load_release
from ilgate.release.robot import RobotCard, is_osc
from ilgate.workspace import Workspace

TRANSLATION_NAMES = ("dx", "dy", "dz")


def primitives_for(
    space: RobotCard, std: np.ndarray, lo: np.ndarray, hi: np.ndarray, scale: float
) -> tuple[Primitive, ...]:
    """Seed 002's primitive library for this robot: ±x/±y/±z end-effector translations of ``scale``
    train std per step, and gripper open/close (the train range's ends; ilgate's OSC: ±1).

    Only an end-effector delta action space has them: the translations are its dx/dy/dz (by name,
    else its first three motion dimensions). A joint space would need the robot's kinematics, which
    ilgate does not have: ConfigError (steer it with ``primitives = none``)."""
    if space.action_kind != "ee_pose_delta":
        raise ConfigError(
            f"seed 002's primitives are end-effector translations; this robot card's actions are "
            f"{space.action_kind} (no kinematics to turn them into one): use --primitives none"
        )
    motion = motion_dims(space)
    named = [space.names.index(n) for n in TRANSLATION_NAMES if n in space.names]
    axes = named if len(named) == 3 else motion[:3]
    if len(axes) < 3:
        raise ConfigError(
            f"the robot card has {len(axes)} motion dimension(s); translation primitives need 3 "
            "(use --primitives none)"
        )
    out = []
    for axis, label in zip(axes, "xyz", strict=True):
        for sign in (1.0, -1.0):
            out.append(
                Primitive(
                    name=f"{'+' if sign > 0 else '-'}{label}",
                    motion={axis: float(sign * scale * std[axis])},
                    grippers=None,
                )
            )
    grip = list(space.gripper_indices)
    if grip:
        osc = is_osc(space)
        out.append(
            Primitive(
                name="gripper_open", motion={}, grippers={i: -1.0 if osc else float(lo[i]) for i in grip}
            )
        )
        out.append(
            Primitive(
                name="gripper_close", motion={}, grippers={i: 1.0 if osc else float(hi[i]) for i in grip}
            )
        )
    return tuple(out)


def _ref(m: CheckpointManifest) -> PartRef:
    return PartRef(checkpoint_id=m.checkpoint_id, content_digest=m.content_digest, stage=m.stage)


def _check_parts(base: CheckpointManifest, world: CheckpointManifest, value: CheckpointManifest) -> None:
    if base.stage == STEERED:
        raise ConfigError(f"checkpoint {base.checkpoint_id} is already steered; steer its base instead")
    if base.stage in PARTS or (base.origin is None and base.stage not in REGISTRY):
        raise ConfigError(f"--checkpoint {base.checkpoint_id} is a {base.stage} checkpoint, not a policy")
    for flag, part, stage in (("--world-model", world, "world_model"), ("--value", value, "value")):
        if part.stage != stage:
            raise ConfigError(
                f"{flag} {part.checkpoint_id} is a {part.stage} checkpoint, not a {stage} "
                f"(ilgate train --stage {stage})"
            )
        if (part.release_id, part.processor_id) != (base.release_id, base.processor_id):
            raise ConfigError(
                f"{flag} {part.checkpoint_id} was trained on release {part.release_id} with processor "
                f"{part.processor_id}; the base {base.checkpoint_id} on {base.release_id} with "
                f"{base.processor_id}: steering needs one release and one processor"
            )
        pf, bf = part.features, base.features
        if (pf.action_key, pf.dims.get(pf.action_key)) != (bf.action_key, bf.dims.get(bf.action_key)):
            raise ConfigError(
                f"{flag} {part.checkpoint_id} predicts with {pf.action_key} of "
                f"{pf.dims.get(pf.action_key)} dimensions; the base acts in {bf.action_key} of "
                f"{bf.dims.get(bf.action_key)}"
            )
        if pf.observation_keys != [k for k in bf.observation_keys if k not in bf.image_shapes]:
            raise ConfigError(
                f"{flag} {part.checkpoint_id} reads {pf.observation_keys}; the base reads "
                f"{bf.observation_keys}"
            )


def steer(
    ws: Workspace,
    checkpoint: str,
    world_model: str,
    value: str,
    *,
    candidates: int = 8,
    primitives: Literal["default", "none"] = "default",
    horizon: int | None = None,
    noise_scale: float | None = None,
    primitive_scale: float = 1.0,
    seed: int = 0,
) -> CheckpointManifest:
    """Write the steered checkpoint of ``checkpoint`` (see the module doc); returns its manifest."""
    t0 = time.perf_counter()
    if candidates < 1:
        raise UsageError(f"--candidates must be >= 1, got {candidates}")
    if primitives not in ("default", "none"):
        raise UsageError(f"--primitives must be default or none, got {primitives!r}")
    if noise_scale is not None and not (noise_scale > 0 and np.isfinite(noise_scale)):
        raise UsageError(f"--noise-scale must be a positive number, got {noise_scale}")
    if not (primitive_scale > 0 and np.isfinite(primitive_scale)):
        raise UsageError(f"--primitive-scale must be a positive number, got {primitive_scale}")
    base_m, world_m, value_m = (read_manifest(ws, i) for i in (checkpoint, world_model, value))
    _check_parts(base_m, world_m, value_m)
    wm_horizon = int(world_m.policy_config.get("horizon", 0))
    T = base_m.chunk_size if horizon is None else horizon
    if T < 1:
        raise UsageError(f"--horizon must be >= 1, got {T}")
    if T > wm_horizon or T > base_m.chunk_size:
        raise ConfigError(
            f"horizon T = {T} must be <= the world model's ({wm_horizon}) and the base's chunk "
            f"K = {base_m.chunk_size}" + ("" if horizon is not None else " (give --horizon)")
        )
    with quiet_stdout():  # lerobot prints while it loads weights; --json owns stdout
        base = load_checkpoint(ws, base_m.checkpoint_id).policy
    if candidates == 1:
        sampler = "single"
    elif base.can_sample:
        if noise_scale is not None:
            raise UsageError(
                f"--noise-scale perturbs a deterministic base; {base_m.stage} has its own sampler"
            )
        sampler = "sampler"
    elif noise_scale is not None:
        sampler = "perturbed"
    else:
        raise ConfigError(
            f"the base {base_m.checkpoint_id} ({base_m.stage}) cannot sample: {candidates} candidates "
            "would be copies of one chunk; give --noise-scale S (perturbed copies) or --candidates 1"
            + (" with the primitives" if primitives == "none" else "")
        )
    if candidates == 1 and primitives == "none":
        raise UsageError("--candidates 1 with --primitives none leaves one candidate: nothing to steer")
    release, _ = load_release(ws, base_m.release_id)
    proc = load_processor(ws, base_m.processor_id)
    st = proc.stats[proc.action_key]
    std, lo, hi = (np.asarray(x, dtype=np.float64) for x in (st.std, st.min, st.max))
    space = action_space(release)
    prims = primitives_for(space, std, lo, hi, primitive_scale) if primitives == "default" else ()
    cfg = SteeringConfig(
        base=_ref(base_m),
        world_model=_ref(world_m),
        value=_ref(value_m),
        candidates=candidates,
        sampler=sampler,
        noise_scale=noise_scale if sampler == "perturbed" else None,
        horizon=T,
        primitives=primitives,
        primitive_set=prims,
        motion_dims=tuple(motion_dims(space)),
        gripper_dims=tuple(space.gripper_indices),
        action_std=tuple(float(x) for x in std),
        seed=seed,
    )
    staging = ws.scratch() / f"steer-staging-{uuid.uuid4().hex}"
    try:
        parts = {"base": base_m, "world_model": world_m, "value": value_m}
        for role in PART_ROLES:
            m = parts[role]
            src = ws.checkpoint_dir(m.checkpoint_id)
            verify_folder(src, m.files, m.checkpoint_id)
            shutil.copytree(src, staging / role)
        atomic_write_json(staging / PARTS_FILE, {r: m.model_dump(mode="json") for r, m in parts.items()})
        return publish_checkpoint(ws, staging, _fields(base_m, cfg, t0))
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def limitations(cfg: SteeringConfig, base: CheckpointManifest) -> list[str]:
    if cfg.sampler == "sampler":
        how = f"{cfg.candidates} draws of the base's own sampler"
    elif cfg.sampler == "perturbed":
        how = (f"the base's chunk and {cfg.candidates - 1} copies offset by Gaussian noise of "
               f"{cfg.noise_scale:g} train std per motion dimension (the base cannot sample)")
    else:
        how = "the base's one chunk"
    prims = ", ".join(p.name for p in cfg.primitive_set) or "none"
    return [
        f"steered (seed 002): each chunk is the best of {how} and the primitives ({prims}) by the value "
        f"model's summed progress over the world model's {cfg.horizon}-step imagination",
        f"base {base.checkpoint_id} ({base.stage}); world model {cfg.world_model.checkpoint_id}; value "
        f"{cfg.value.checkpoint_id}: nothing was retrained (steps 0)",
        "inference runs one world-model rollout per candidate per request: time it against the deadline "
        "(delay_drop's measured latency)",
    ]


def _fields(base: CheckpointManifest, cfg: SteeringConfig, t0: float) -> dict:
    commit, dirty = code_commit()
    empty = Curve(step=[], values={})
    return {
        "format": FORMAT,
        "release_id": base.release_id,
        "processor_id": base.processor_id,
        "stage": STEERED,
        "family": "ilgate.steer",
        "policy_config": cfg.model_dump(mode="json"),
        "train_config": {},
        "seed": cfg.seed,
        "steps": 0,
        "n_obs_steps": base.n_obs_steps,
        "chunk_size": base.chunk_size,
        "n_action_steps": base.n_action_steps,
        "controller_rate_hz": base.controller_rate_hz,
        "request_rate_hz": base.request_rate_hz,
        "aggregation": base.aggregation,
        "aggregation_weight": base.aggregation_weight,
        "features": base.features,
        "code_commit": commit,
        "code_dirty": dirty,
        "code_digest": code_digest(),
        "dependencies_digest": lock_digest(),
        "key_versions": dependencies()[1],
        "curves": Curves(train=empty, val=empty),
        "evaluator_version": ilgate.EVALUATOR_VERSION,
        "device": "cpu",
        "world_size": 1,
        "limitations": limitations(cfg, base),
        "measurements": Measurements(
            wall_time_s=time.perf_counter() - t0,
            steps_per_s=0.0,
            resumed_from_step=None,
            torch_threads=1,
            peak_rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
            machine=f"{platform.platform()} {platform.processor() or platform.machine()}",
        ),
    }
