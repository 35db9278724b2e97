"""Dataset strings reach reports, plots and the terminal as written, never as markup.

A release whose task name carries Markdown and HTML, whose action names carry mathtext, and whose
group values carry rich markup goes through freeze, show, train and gate run: report.md escapes
the task name (report.html already does), the plots draw the action name literally instead of
dying in matplotlib's mathtext parser, and `show` prints the group value instead of dying in
rich's markup parser.
"""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from ilgate.cli import app
from ilgate.processor import freeze_processor
from ilgate.release.freeze import FreezeOptions, freeze_dataset
from ilgate.release.manifest import SIDECAR
from ilgate.release.splits import SplitRequest
from ilgate.release.synthetic import write_ilgate_dataset
from ilgate.report.plots import subplots, svg
from ilgate.train.loop import train
from ilgate.workspace import init_workspace

TASK = "<script>alert(1)</script> **lift** [x](http://example.com) `t` | _y_"
MATH = r"$\undefinedmacro{$"
MARKUP = "[/red]"
OFFLINE_ONLY = '[ladder]\nname = "t"\n\n[[gate]]\nname = "offline"\nframes = 8\ntrace_frames = 4\n'


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("hostile")
    source = write_ilgate_dataset(root / "source", n_episodes=12)
    sidecar = json.loads((source / SIDECAR).read_text())
    sidecar["task_card"]["task"] = TASK
    sidecar["task_card"]["action_names"][3] = MATH
    for entry in sidecar["episodes"].values():
        if entry["groups"]["scene"] == "scene_0":
            entry["groups"]["scene"] = MARKUP
    (source / SIDECAR).write_text(json.dumps(sidecar))
    ws = init_workspace(root / "ws")
    split = SplitRequest(split_by=("operator",), val={"operator": ("op_b",)}, test={"operator": ("op_c",)})
    rel = freeze_dataset(ws, source, FreezeOptions(split=split))
    proc = freeze_processor(ws, rel.release_id)
    ckpt = train(ws, "bc", rel.release_id, proc.processor_id,
                 {"policy": {"dim_model": 16, "n_heads": 2, "dim_feedforward": 32, "n_encoder_layers": 1},
                  "train": {"steps": 2, "batch_size": 8, "val_every": 2}}, progress=False).checkpoint_id
    (ws.root / "offline.toml").write_text(OFFLINE_ONLY)
    return ws, rel.release_id, ckpt


def invoke(ws, monkeypatch, *args):
    monkeypatch.chdir(ws.root)
    result = CliRunner().invoke(app, list(args))
    assert result.exception is None or isinstance(result.exception, SystemExit), repr(result.exception)
    return result


def test_show_prints_a_group_value_that_looks_like_rich_markup(world, monkeypatch):
    ws, rid, _ = world
    result = invoke(ws, monkeypatch, "show", rid)
    assert result.exit_code == 0, result.output
    assert MARKUP in result.stdout


def test_gate_run_plots_mathtext_literally_and_escapes_markdown(world, monkeypatch):
    ws, _, ckpt = world
    result = invoke(ws, monkeypatch, "gate", "run", "--checkpoint", ckpt, "--gates", "offline.toml", "--json")
    assert result.exit_code in (0, 3), result.output
    report_dir = ws.root / json.loads(result.stdout)["report_path"]
    report_dir = report_dir if report_dir.is_dir() else report_dir.parent
    md = (report_dir / "report.md").read_text()
    assert r"Task ``<script>alert(1)</script> **lift** [x](http://example.com) `t` | _y_``," in md
    assert "<script>" not in md.replace("``<script>", "")  # raw HTML only inside the code span
    html = (report_dir / "report.html").read_text()
    assert "&lt;script&gt;alert(1)&lt;/script&gt;" in html and "<script>alert" not in html
    assert "undefinedmacro" in html  # the action name's trace was drawn (as text paths' ids or title)


def test_markdown_cells_escape_emphasis_links_html_and_pipes():
    from ilgate.report.markdown import _cell

    assert _cell("**b** _i_ [l](u) <i>x</i> a|b snake_case") == \
        r"\*\*b\*\* \_i\_ \[l\](u) &lt;i&gt;x&lt;/i&gt; a\|b snake_case"


@pytest.mark.parametrize("label", [MATH, "$x$", "a $5 and $6 b", r"\$"])
def test_plot_labels_are_never_mathtext(label):
    fig, ax = subplots(3.0, 2.0)
    ax = ax[0, 0]
    ax.plot([1, 2], [1, 10], label=label)
    ax.set_title(label)
    ax.set_xticks([1, 2], [label, "b"])
    ax.set_yscale("log")  # numeric tick labels keep matplotlib's own math formatting
    ax.legend()
    assert svg(fig).startswith("<svg")
