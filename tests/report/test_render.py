"""report.md and report.html render each gate's part from the section the gate declares; the
figures are byte-stable SVG."""

from __future__ import annotations

from ilgate.report.html import render_html
from ilgate.report.markdown import render_markdown
from ilgate.report.plots import curves_figure, stairs, subplots, svg
from ilgate.report.section import GateSection, cell

SHA = "ab" * 32
REPORT = {
    "run_id": "run-0000000000000001",
    "digest": SHA,
    "inputs": {
        "checkpoint": {"id": "ckpt-1", "manifest": {"sha256": SHA}},
        "release": {"id": "rel-1", "manifest": {"sha256": SHA}},
        "processor": {"id": "proc-1", "manifest": {"sha256": SHA}},
        "gate_file": {"path": "gates/ladder.toml", "sha256": SHA},
        "code": {"commit": "c0ffee", "dirty": False, "source_digest": SHA},
        "evaluator_version": "1",
        "baseline": None,
    },
    "task": {"task": "lift", "env_name": "Lift", "controller": "OSC_POSE", "fps": 20},
    "ladder": {"name": "default"},
    "candidate": {"checkpoint_id": "ckpt-1", "stage": "bc"},
    "baseline": None,
    "gates": [
        {
            "gate": "newgate",
            "status": "pass",
            "owner": "its owner",
            "reason": "",
            "thresholds": [],
            "metrics": {"shown": 0.5, "hidden": 2},
            "baseline_metrics": None,
            "details": {},
            "artifacts": [],
        }
    ],
    "checklist": [],
}
SECTION = GateSection(headline=("shown", "absent"), tables=(("A table", ["k", "v"], [["x", "1|2"]]),),
                      figures=(("A figure", "<svg>drawn</svg>"),))


def test_markdown_shows_the_headline_metrics_and_tables_a_gate_declares():
    md = render_markdown(REPORT, {"newgate": SECTION})
    assert "### newgate\n\n| metric | candidate | baseline |\n|---|---|---|\n| shown | 0.5 | — |\n" in md
    assert "| hidden |" not in md and "absent" not in md  # only declared metrics the run reported
    assert "**A table**\n\n| k | v |\n|---|---|\n| x | 1\\|2 |" in md
    assert "drawn" not in md  # figures are for the HTML page


def test_a_gate_without_a_headline_has_no_markdown_section():
    md = render_markdown(REPORT, {"newgate": GateSection(tables=SECTION.tables)})
    assert "### newgate" not in md and "A table" not in md
    assert render_markdown(REPORT, {}) == md


def test_html_shows_tables_figures_and_every_metric():
    page = render_html(REPORT, {"newgate": SECTION})
    assert "<h3>A table</h3>" in page and "<td>1|2</td>" in page
    assert "<figure><svg>drawn</svg><figcaption>A figure</figcaption></figure>" in page
    assert "All 2 metrics" in page
    assert render_html(REPORT, {}).count("<figure>") == 0


def test_figures_are_byte_stable():
    def draw() -> str:
        fig, ax = subplots(3.0, 2.0)
        assert stairs(ax[0, 0], {"edges": [0.0, 1.0, 2.0], "counts": [3, 1]}, "x", "#000000")
        return svg(fig)

    assert draw() == draw() and draw().startswith("<svg")
    fig, ax = subplots(3.0, 2.0)
    assert not stairs(ax[0, 0], {"edges": [0.0, 1.0], "counts": [0]}, "x", "#000000")  # nothing to draw


def test_training_curves_come_from_the_manifest_shape():
    curves = {"train": {"step": [1, 2, 3], "values": {"loss": [1.0, 0.5, 0.25]}},
              "val": {"step": [3], "values": {"loss": [0.4]}}}
    title, drawn = curves_figure(curves)
    assert title == "Training and validation curves" and drawn == curves_figure(curves)[1]
    assert curves_figure(None) is None and curves_figure({}) is None


def test_cells():
    assert cell(None) == "—" and cell(0.123456) == "0.123" and cell(0.05, 1000.0) == "50" and cell(3) == "3"
