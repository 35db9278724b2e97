"""The study's report: study.md (the tables, the seed's claim checked here) and study.png."""

from __future__ import annotations

from typing import Any

from ilgate.report.markdown import md_text
from ilgate.report.plots import png
from ilgate.study.presets import PRESETS, SEED_SQUARE
from ilgate.study.table import change, column_id, gripper_dims, separate, trend

LABEL = {
    "window_mlp": "BC, stacked-window MLP (seed 000's baseline)",
    "window_bc": "BC, causal transformer",
    "latent_forecast": "latent forecast (seed 000's policy)",
}
SHORT = {"window_mlp": "MLP BC", "window_bc": "transformer BC", "latent_forecast": "latent forecast"}


def _head(col: str) -> str:
    preset, stage = col.split("/")
    return f"{SHORT[stage]} · {preset}"


def _iv(x: dict | None, fmt: str = "{:.4f}") -> str:
    if not x:
        return "—"
    if x.get("ci_low") is None:
        return fmt.format(x["mean"])
    return f"{fmt.format(x['mean'])} [{fmt.format(x['ci_low'])}, {fmt.format(x['ci_high'])}]"


def _pct(x: float | None) -> str:
    """A relative change, e.g. "+18%"; "±0%" rather than "-0%"."""
    if x is None:
        return "—"
    return "±0%" if round(100 * x) == 0 else f"{x:+.0%}"


def _num(x: float | None, fmt: str = "{:.4g}") -> str:
    return "—" if x is None else fmt.format(x)


def _success(s: dict | None) -> str:
    if s is None:
        return "not run"
    if s.get("skipped"):
        return "skipped"
    seeds = ", ".join(_num(r, "{:.2f}") for r in s["per_seed"])
    interval = f"[{s['ci_low']:.2f}, {s['ci_high']:.2f}]"
    return f"{s['successes']}/{s['episodes']} = {s['rate']:.2f} {interval} (seeds: {seeds})"


def _marked(row: dict) -> set[str]:
    return {c for d in row["disagreements"] for c in (d["lower_mse"], d["higher_success"])}


def _table(head: list[str], rows: list[list[str]]) -> list[str]:
    return [
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
        *["| " + " | ".join(r) + " |" for r in rows],
    ]


def markdown(content: dict[str, Any], study_id: str) -> str:
    cols, table = content["columns"], content["table"]
    names = content["action_names"]
    grip = gripper_dims(names, len(names or [])) if names else []
    split = content["splits"]
    lines = [
        f"# Window study {study_id} — {md_text(content['task'])} ({content['release_id']})",
        "",
        "Seed 000's Table 2 experiment (test action MSE per observation window W) on this release, with "
        "the seed's own BC baseline, a stronger transformer BC, and closed-loop success beside it.",
        "",
        "Columns (model · preset):",
        *[f"- **{_head(c)}** — {LABEL[c.split('/')[1]]}" for c in cols],
        "",
        "Presets:",
        *[f"- **{p}**: {PRESETS[p].source}." for p in content["presets"]],
        "",
        f"Data: the release's episode-level splits — train {split['train']['episodes']} episodes "
        f"({split['train']['frames']} frames), val {split['val']['episodes']} ({split['val']['frames']}), "
        "test "
        f"{split['test']['episodes']} ({split['test']['frames']}); no episode is on two sides. Seed 000 "
        "instead "
        "split its windows 80/10/10 at random, which puts neighbouring frames of one episode on both sides "
        "and so flatters its test MSE. Weights are chosen on val (each preset's monitored loss); test is "
        f"scored once, on those weights, and chooses nothing. Training seeds {content['seeds']}"
        + (
            " (fewer than the 3 the study is meant for: intervals are wide or absent)"
            if len(content["seeds"]) < 3
            else ""
        )
        + "; "
        f"budget: {_budget(content)}"
        + (f"; model fields over the presets': {content['model']}" if content["model"] else "")
        + (f"; batch {content['batch_size']} for every preset" if content["batch_size"] else "")
        + ".",
        "",
    ]

    lines += ["## Test action MSE, normalised units (the layout of seed 000's Table 2)", "",
              "Mean over training seeds [95 % Student-t interval]; lower is better. † = this column's order "
              "against another at the same W disagrees with their closed-loop success (see below).", ""]
    rows = []
    for row in table:
        marked = _marked(row)
        rows.append([str(row["window"]), *[_iv(row["cells"][c]["action_mse"]) + (" †" if c in marked else "")
                                           for c in cols]])
    lines += _table(["W", *[_head(c) for c in cols]], rows) + [""]

    arm = [n for i, n in enumerate(names or []) if i not in grip]
    lines += [
        "## Test action MSE by part, normalised and raw action units",
        "",
        f"arm = mean over {', '.join(arm) or 'every dimension'}; gripper = "
        f"{', '.join(names[i] for i in grip) if grip else '— (no dimension named gripper)'}, apart because "
        "its ±1 switches dominate a mean. Raw: prediction and target through the processor's unnormaliser "
        f"({content['action_units'] or 'the release units'}).",
        "",
    ]
    rows = []
    for row in table:
        for c in cols:
            e = row["cells"][c]
            rows.append([str(row["window"]), _head(c), *[_iv(e[k]) for k in (
                "action_mse", "arm_mse", "gripper_mse", "action_mse_raw", "arm_mse_raw", "gripper_mse_raw")]])
    lines += _table(
        ["W", "column", "all", "arm", "gripper", "all (raw)", "arm (raw)", "gripper (raw)"], rows
    ) + [""]

    lines += _closed_loop(content) + [""]

    dim_names = names or [f"a{i}" for i in range(len(table[0]["cells"][cols[0]]["dims"]))]
    lines += ["## Test MSE per action dimension (normalised / raw)", ""]
    rows = [
        [
            str(row["window"]),
            _head(c),
            *[
                f"{n:.4g} / {r:.4g}"
                for n, r in zip(row["cells"][c]["dims"], row["cells"][c]["dims_raw"], strict=True)
            ],
        ]
        for row in table
        for c in cols
    ]
    lines += _table(["W", "column", *dim_names], rows) + [""]

    lines += [
        "## Per cell: latent forecast's own terms, selection and size",
        "",
        "Latent-prediction and reconstruction MSE on test (latent_forecast only); the selected weights' val "
        "value of the preset's monitored loss; the selected step and the steps run per training seed.",
        "",
    ]
    rows = []
    for row in table:
        for c in cols:
            e = row["cells"][c]
            steps = ", ".join(f"{b}/{s}" for b, s in zip(e["best_step"], e["steps_run"], strict=True))
            rows.append(
                [
                    str(row["window"]),
                    _head(c),
                    _iv(e["latent_mse"]),
                    _iv(e["recon_mse"]),
                    f"{_iv(e['val_monitor'])} ({e['monitor']})",
                    steps,
                    str(e["stopped_early"]),
                    f"{e['params']:,}",
                ]
            )
    lines += _table(["W", "column", "latent-prediction MSE", "reconstruction MSE", "val, monitored loss",
                     "best/run steps", "early stops", "params"], rows) + [""]

    lines += ["## Seed 000's Square claim, here", "", *[f"- {s}" for s in claim_lines(content)], ""]
    return "\n".join(lines) + "\n"


def _budget(content: dict) -> str:
    parts = []
    for p in content["presets"]:
        pr = PRESETS[p]
        if pr.steps is not None:
            parts.append(f"{p} {content['steps'] or pr.steps} steps")
        else:
            cap = f", capped at {content['steps']} steps" if content["steps"] else ""
            parts.append(f"{p} up to {pr.max_epochs} epochs{cap}")
    return "; ".join(parts)


def _closed_loop(content: dict) -> list[str]:
    cols, table = content["columns"], content["table"]
    sim = content["closed_loop"]
    lines = ["## Closed-loop success (the simulation gate)", ""]
    if sim is None:
        return lines + ["Not run (--episodes 0)."]
    epochs = ", ".join(sim["epochs"]) or "none"
    bias = "held out from train" if sim["held_out"] else "train saw them too: not a held-out bias"
    lines += [
        f"Every training seed's checkpoint rolled out {sim['episodes']} times on the same held-out seeds "
        f"(from {sim['seed']}, scene {sim['scene']}, horizon {sim['horizon'] or 'the task card’s'}; "
        f"observations biased by calibration epochs {epochs}, {bias}), through the simulation gate: "
        "successes / rollouts [95 % Wilson]. The Wilson interval counts rollouts as independent, so it does "
        "not widen for training-seed variance; the per-seed rates are beside it.",
        "",
    ]
    rows = []
    for row in table:
        marked = _marked(row)
        rows.append(
            [
                str(row["window"]),
                *[_success(row["cells"][c]["success"]) + (" †" if c in marked else "") for c in cols],
            ]
        )
    lines += _table(["W", *[_head(c) for c in cols]], rows) + [""]
    skipped = {e["success"]["skipped"] for row in table for e in row["cells"].values()
               if e["success"] and e["success"].get("skipped")}
    if skipped:
        lines += [f"Skipped by the gate: {'; '.join(sorted(skipped))}.", ""]
    found = [(row["window"], d) for row in table for d in row["disagreements"]]
    if not found:
        lines.append("Offline MSE and closed-loop success agree in order at every window (no †).")
        return lines
    lines.append("Where offline MSE and closed-loop success disagree (†):")
    for w, d in found:
        lo, hi = (
            next(r for r in table if r["window"] == w)["cells"][k]
            for k in (d["lower_mse"], d["higher_success"])
        )
        lines.append(
            f"- W={w}: {_head(d['lower_mse'])} has the lower MSE ({lo['action_mse']['mean']:.4f} vs "
            f"{hi['action_mse']['mean']:.4f}; t intervals {'separate' if d['mse_separate'] else 'overlap'}) "
            f"but the lower success ({lo['success']['rate']:.2f} vs {hi['success']['rate']:.2f}; Wilson "
            f"intervals {'separate' if d['success_separate'] else 'overlap'})."
        )
    return lines


def claim_lines(content: dict) -> list[str]:
    """Seed 000 on Square: latent forecast −14 % against its BC at W = 1, flat to W = 64, BC degrading."""
    table, windows = content["table"], content["windows"]
    if len(windows) < 2:
        return ["One window only: no trend to read."]
    seed_rel = (SEED_SQUARE[1][0] - SEED_SQUARE[1][1]) / SEED_SQUARE[1][1]
    seed_lf = (SEED_SQUARE[64][0] - SEED_SQUARE[1][0]) / SEED_SQUARE[1][0]
    seed_bc = (SEED_SQUARE[64][1] - SEED_SQUARE[1][1]) / SEED_SQUARE[1][1]
    w0, w1 = windows[0], windows[-1]
    out = [
        f"Seed 000, Square: latent forecast {_pct(seed_rel)} against its BC at W=1; from W=1 to W=64 latent "
        f"forecast {seed_lf:+.1%} (flat), BC {_pct(seed_bc)} (degrades). Here W={w0} to W={w1}:"
    ]
    for p in content["presets"]:
        lf, mlp, tbc = (column_id(p, s) for s in ("latent_forecast", "window_mlp", "window_bc"))
        first = table[0]["cells"]
        if lf not in first or mlp not in first:
            out.append(f"{p}: needs both latent_forecast and window_mlp columns to check the claim.")
            continue
        a, b = first[lf]["action_mse"], first[mlp]["action_mse"]
        rel = (a["mean"] - b["mean"]) / b["mean"]
        sep = separate(a, b)
        lf_chg, mlp_chg = change(table, lf), change(table, mlp)
        spread = ("one training seed: no interval" if a.get("ci_low") is None or b.get("ci_low") is None
                  else f"t intervals {'separate' if sep else 'overlap'}")
        parts = [
            f"latent forecast {_pct(rel)} against the MLP BC at W={w0} ({spread})",
            f"latent forecast {_pct(lf_chg)} ({trend(lf_chg)})",
            f"MLP BC {_pct(mlp_chg)} ({trend(mlp_chg)})",
        ]
        if tbc in first:
            t = first[tbc]["action_mse"]
            parts.append(
                f"transformer BC {_pct(change(table, tbc))} ({trend(change(table, tbc))}), latent forecast "
                f"{_pct((a['mean'] - t['mean']) / t['mean'])} against it at W={w0}"
            )
        checks = [rel < 0 and sep, trend(lf_chg) == "flat", trend(mlp_chg) == "degrades"]
        verdict = (
            "holds"
            if all(checks)
            else "does not hold"
            if not any(checks)
            else "holds in part ("
            + ", ".join(
                n
                for n, ok in zip(
                    ("lower MSE at the first window", "flat latent forecast", "degrading BC"),
                    checks,
                    strict=True,
                )
                if ok
            )
            + " only)"
        )
        out.append(f"{p}: " + "; ".join(parts) + f". The claim {verdict} under this preset.")
    return out


def plot(content: dict) -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sim = content["closed_loop"] is not None
    fig, axes = plt.subplots(1, 2 if sim else 1, figsize=(10 if sim else 5.2, 3.4), dpi=110, squeeze=False)
    ws = content["windows"]
    for col in content["columns"]:
        cells = [row["cells"][col] for row in content["table"]]
        y = [c["action_mse"]["mean"] for c in cells]
        err = [
            [
                m - (c["action_mse"]["ci_low"] if c["action_mse"]["ci_low"] is not None else m)
                for m, c in zip(y, cells, strict=True)
            ],
            [
                (c["action_mse"]["ci_high"] if c["action_mse"]["ci_high"] is not None else m) - m
                for m, c in zip(y, cells, strict=True)
            ],
        ]
        axes[0, 0].errorbar(ws, y, yerr=err, marker="o", capsize=3, label=_head(col))
        if sim and all(c["success"] and not c["success"].get("skipped") for c in cells):
            r = [c["success"]["rate"] for c in cells]
            axes[0, 1].errorbar(
                ws,
                r,
                yerr=[
                    [v - c["success"]["ci_low"] for v, c in zip(r, cells, strict=True)],
                    [c["success"]["ci_high"] - v for v, c in zip(r, cells, strict=True)],
                ],
                marker="o",
                capsize=3,
                label=_head(col),
            )
    # Without closed-loop success there is one panel, and the second label goes unused.
    labels = ("test action MSE (normalised, 95 % t)", "closed-loop success (95 % Wilson)")
    for ax, ylabel in zip(axes[0], labels, strict=False):
        ax.set_xscale("log", base=2)
        ax.set_xticks(ws, [str(w) for w in ws])
        ax.set_xlabel("observation window W (frames)")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7)
    axes[0, 0].set_title(f"window study — {content['task']}")
    return png(fig)  # labels as written (dataset strings), no stamp in the bytes
