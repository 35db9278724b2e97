"""The study's table on hand-made cells: intervals, the gripper apart, disagreements, the claim."""

import pytest

from ilgate.statistics import t_interval, wilson
from ilgate.study.report import claim_lines, markdown
from ilgate.study.table import build_table, disagreements, gripper_dims

NAMES = ["dx", "dy", "gripper"]


def _cell(stage, w, seed, mse, successes=None, preset="seed000"):
    dims = [mse, mse, 4 * mse]  # the gripper dominates the mean
    rec = {
        "preset": preset,
        "stage": stage,
        "n_obs_steps": w,
        "seed": seed,
        "params": 10,
        "monitor": "loss",
        "action_mse": sum(dims) / 3,
        "action_mse_dims": dims,
        "action_mse_raw": sum(dims) / 12,
        "action_mse_raw_dims": [d / 4 for d in dims],
        "latent_mse": 0.1 if stage == "latent_forecast" else None,
        "recon_mse": 0.2 if stage == "latent_forecast" else None,
        "val_monitor": mse,
        "best_step": 5,
        "steps_run": 9,
        "stopped_early": True,
    }
    if successes is not None:
        rec["closed_loop"] = {"skipped": None, "seeds": [10, 11, 12, 13], "successes": successes}
    return rec


def test_gripper_dims_by_name_only_when_names_fit():
    assert gripper_dims(NAMES, 3) == [2] and gripper_dims(NAMES, 4) == [] and gripper_dims(None, 3) == []


def test_intervals_gripper_and_success_across_training_seeds():
    cells = [_cell("window_mlp", 1, s, m, ok) for s, m, ok in
             ((0, 0.10, [True, False, False, False]), (1, 0.12, [True, True, False, False]),
              (2, 0.14, [False, False, False, False]))]
    entry = build_table(cells, ["seed000/window_mlp"], [1], NAMES)[0]["cells"]["seed000/window_mlp"]
    assert entry["arm_mse"]["mean"] == pytest.approx(0.12) and entry["gripper_mse"]["mean"] == pytest.approx(
        0.48
    )
    mean, lo, hi = t_interval([c["action_mse"] for c in cells])
    assert (entry["action_mse"]["mean"], entry["action_mse"]["ci_low"], entry["action_mse"]["ci_high"]) == (
        mean,
        lo,
        hi,
    )
    s = entry["success"]
    assert (s["successes"], s["episodes"]) == (3, 12) and (s["ci_low"], s["ci_high"]) == wilson(3, 12)
    assert s["per_seed"] == [0.25, 0.5, 0.0] and entry["stopped_early"] == 3


def test_a_disagreement_is_lower_mse_with_lower_success():
    cells = [_cell("window_mlp", 8, s, 0.10 + 0.001 * s, [False] * 4) for s in range(3)]
    cells += [_cell("latent_forecast", 8, s, 0.20 + 0.001 * s, [True] * 4) for s in range(3)]
    cells += [_cell("window_bc", 8, s, 0.30 + 0.001 * s, [False] * 4) for s in range(3)]
    cols = ["seed000/window_mlp", "seed000/window_bc", "seed000/latent_forecast"]
    row = build_table(cells, cols, [8], NAMES)[0]
    assert row["disagreements"] == [
        {"lower_mse": "seed000/window_mlp", "higher_success": "seed000/latent_forecast", "mse_separate": True,
         "success_separate": True}]
    # window_bc has both the higher MSE and the lower success than latent_forecast: they agree.
    assert disagreements({k: v for k, v in row["cells"].items() if k != "seed000/window_mlp"}) == []
    content = _content(cells, cols, [8])
    md = markdown(content, "study-x")
    assert "MLP BC · seed000 has the lower MSE" in md and md.count("†") >= 4


def _content(cells, cols, windows):
    return {
        "columns": cols,
        "table": build_table(cells, cols, windows, NAMES),
        "action_names": NAMES,
        "action_units": "u",
        "release_id": "rel-x",
        "task": "square",
        "presets": ["seed000"],
        "windows": windows,
        "seeds": [0, 1, 2],
        "steps": None,
        "batch_size": None,
        "model": {},
        "splits": {k: {"episodes": 1, "frames": 10} for k in ("train", "val", "test")},
        "closed_loop": {
            "episodes": 4,
            "seed": 10,
            "scene": "default",
            "horizon": None,
            "epochs": ["cal2"],
            "held_out": True,
        },
    }


def test_the_seed_claim_is_read_per_preset():
    cols = ["seed000/window_mlp", "seed000/window_bc", "seed000/latent_forecast"]
    # The seed's own Square numbers (latent forecast flat, BC +18 %) read as "holds".
    table2 = {1: (0.139408, 0.162013), 64: (0.140046, 0.191729)}
    cells = []
    for w, (lf, bc) in table2.items():
        for s in range(3):
            eps = 1e-4 * s
            cells += [_cell("latent_forecast", w, s, lf / 2 + eps), _cell("window_mlp", w, s, bc / 2 + eps),
                      _cell("window_bc", w, s, bc / 2 + eps)]
    lines = claim_lines(_content(cells, cols, [1, 64]))
    assert lines[0].startswith("Seed 000, Square: latent forecast -14% against its BC at W=1")
    assert "latent forecast -14% against the MLP BC at W=1 (t intervals separate)" in lines[1]
    assert lines[1].endswith("The claim holds under this preset.")


def test_one_training_seed_is_not_read_as_overlapping_intervals():
    cols = ["seed000/window_mlp", "seed000/latent_forecast"]
    cells = [_cell("latent_forecast", 1, 0, 0.104), _cell("window_mlp", 1, 0, 0.100),
             _cell("latent_forecast", 64, 0, 0.09), _cell("window_mlp", 64, 0, 0.15)]
    lines = claim_lines({**_content(cells, cols, [1, 64]), "seeds": [0]})
    assert "latent forecast +4% against the MLP BC at W=1 (one training seed: no interval)" in lines[1]
    assert "intervals overlap" not in lines[1]


def test_a_hostile_task_name_is_drawn_and_written_as_text():
    from ilgate.study.report import plot

    cells = [_cell("window_mlp", 8, s, 0.10 + 0.001 * s, [False, True, False, False]) for s in range(3)]
    content = {**_content(cells, ["seed000/window_mlp"], [8]), "task": r"$\undefinedmacro{$ **x** <b>|"}
    assert plot(content)[:8] == b"\x89PNG\r\n\x1a\n"  # mathtext would have raised while drawing
    title = markdown(content, "study-x").splitlines()[0]
    assert title == r"# Window study study-x — $\\undefinedmacro{$ \*\*x\*\* &lt;b&gt;\| (rel-x)"
