"""Every registered rung, tiny but real, through training and the whole default gate ladder.

Real scripted Lift data, a real frozen release and processor, real lerobot ACT and diffusion /
ilgate window networks, real robosuite rollouts; sizes are cut (20 training steps, one short
episode per rollout gate, a 2 x 1 fault grid) so this runs in about a minute. The promotion *rule* is
tested in test_ladder_rule.py; here the point is that each rung obeys the policy interface
every gate relies on and that the ladder report comes out whole.
"""

from __future__ import annotations

import json
import re

from ilgate.hashing import digest
from ilgate.ladder import run_ladder
from ilgate.policies import REGISTRY
from ilgate.workspace import default_gate_text
from tests.gates.timing_world import world

TINY_POLICY = {
    "bc": {"dim_model": 16, "n_heads": 2, "dim_feedforward": 32, "n_encoder_layers": 1},
    "chunked": {"dim_model": 16, "n_heads": 2, "dim_feedforward": 32, "n_encoder_layers": 1},
    "act": {"dim_model": 16, "n_heads": 2, "dim_feedforward": 32, "n_encoder_layers": 1,
            "n_vae_encoder_layers": 1},
    "diffusion": {"down_dims": [16, 32], "diffusion_step_embed_dim": 16, "num_inference_steps": 3},
    "intent": {"d_model": 16, "n_layers": 1, "latent_dim": 4, "traj_frames": 8, "label_fraction": 1.0},
}


def tiny_gate_file(path):
    text = default_gate_text()
    text = re.sub(r"^episodes = \d+", "episodes = 1\nhorizon = 30", text, flags=re.M)
    text = re.sub(r"^frames = \d+", "frames = 16", text, flags=re.M)
    text = re.sub(r"^latency_steps = \[[^\]]*\]", "latency_steps = [0, 4]", text, flags=re.M)
    text = re.sub(r"^drop_rates = \[[^\]]*\]", "drop_rates = [0.0]", text, flags=re.M)
    # The intent rung needs an instruction: here none (its intention from each episode's start);
    # the simulation gate also tells it each label it learned once, for steerability.
    text += "\n[instruction]\ninitial_state = true\n"
    path.write_text(text)
    return path


def test_every_rung_goes_through_every_gate(tmp_path):
    w = world()
    gate_file = tiny_gate_file(tmp_path / "tiny.toml")
    stages = (*REGISTRY, "chunked+steer")  # and chunked wrapped in seed 002's steering, above its base
    config = {"policy": TINY_POLICY, "train": {"val_every": 10}}
    out = run_ladder(w.ws, w.release.release_id, w.processor.processor_id, stages=stages, seeds=1, steps=20,
                     batch_size=16, gate_file=gate_file, config=config, keep_going=True, progress=False)
    report = json.loads((w.ws.reports / out.ladder_id / "ladder.json").read_text())
    assert [r["stage"] for r in report["rungs"]] == list(stages)
    for rung in report["rungs"]:
        # every gate ran (keep_going) on every rung: none was skipped for lack of an interface
        assert set(rung["gate_status"]) == {"offline", "sequence_replay", "simulation", "delay_drop",
                                            "shadow", "hardware_card"}, rung["stage"]
        assert "skipped" not in rung["gate_status"].values(), (rung["stage"], rung["gate_status"])
        assert rung["metrics"]["simulation.episodes"]["mean"] == 1
        assert rung["metrics"]["delay_drop.invariant_violations"]["mean"] == 0
    # 20 training steps do not lift a cube: nothing is promoted and the report says why
    assert out.approved_stage is None and out.decision == "reject"
    assert all(not r.promoted and r.reason for r in out.rungs)
    assert out.verdict.startswith("reject: no rung promoted; best rung ")
    md = (w.ws.reports / out.ladder_id / "ladder.md").read_text()
    assert "| rung | own gates | promoted |" in md and f"**Verdict:** {out.verdict}" in md
    # Every rung's inference time as delay_drop measured it, outside the ladder's digest.
    timing = report["unhashed"]["timing"]
    assert [t["stage"] for t in timing] == list(stages)
    assert all(t["inference_p50_ms"] > 0 and t["deadline_miss_rate_nominal"] is not None for t in timing)
    assert "## Inference and deadlines" in md
    content = {k: v for k, v in report.items() if k not in ("unhashed", "ladder_id", "digest")}
    assert report["digest"] == digest(content)
    # every rung against every lower rung, on the same seeds
    n = len(stages)
    assert len(report["pairwise"]) == n * (n - 1) // 2
    assert all(p["gain"]["episodes"] == 1 for p in report["pairwise"])
    # the two ladder-wide checklist rows, with the mode-averaging measurement and the ablation
    rows = {c["id"]: c for c in report["checklist"]}
    assert set(rows) == {"bc_failure", "act_gain_separated"}
    assert rows["bc_failure"]["status"] in ("evidence", "open") and rows["bc_failure"]["evidence"]
    modes = report["mode_averaging"]
    assert [m["stage"] for m in modes["rungs"]] == list(stages) or modes["note"]
    assert all(0 <= m["between"] <= 1 for m in modes["rungs"])
    steered = next(r for r in out.rungs if r.stage == "chunked+steer")
    path = w.ws.root / "manifests" / "checkpoints" / f"{steered.representative}.json"
    manifest = json.loads(path.read_text())
    chunked = next(r for r in out.rungs if r.stage == "chunked")
    assert manifest["stage"] == "steer"
    assert manifest["policy_config"]["base"]["checkpoint_id"] == chunked.representative
    cfg = manifest["policy_config"]
    assert cfg["sampler"] == "perturbed" and cfg["candidates"] == 8
    ablation = report["aggregation_ablation"]
    assert ablation["stage"] == "act" and ablation["episodes"] == 1 and ablation["coefficient"] == 0.01
    assert any(
        line.startswith("aggregation: both trained with aggregation none; ablation of act on 1 matched")
        for line in rows["act_gain_separated"]["evidence"]
    )
