"""ladder.md and ladder.png draw gate-file and dataset text as written (issue 11's markup rule)."""

from __future__ import annotations

from ilgate.ladder.render import SHOWN, markdown, plot


def _content(reason: str, evidence: str) -> dict:
    rung = {
        "stage": "bc",
        "own_gates": False,
        "promoted": False,
        "metrics": {},
        "reason": reason,
        "gain": None,
    }
    return {"release_id": "rel-x", "processor_id": "proc-x", "seeds": 1, "train": {}, "episodes": None,
            "approved_stage": None, "approved_checkpoint": None, "verdict": "nothing promoted",
            "rungs": [rung], "pairwise": [],
            "checklist": [{"status": "open", "text": "row", "evidence": [evidence]}]}


def test_reasons_and_evidence_cannot_add_cells_links_or_html():
    md = markdown(_content("missed `x` | <img src=x> [a](http://e) *b*", "ev | <script>"), "ladder-x")
    row = next(line for line in md.splitlines() if line.startswith("| bc |"))
    # every | of the reason is escaped, so the row has exactly the table's cells
    assert row.replace("\\|", "").count("|") == 6 + len(SHOWN)
    assert "<img" not in md and "<script>" not in md and "&lt;img src=x&gt;" in md
    assert r"\[a\](http://e) \*b\*" in row and r"  - ev \| &lt;script&gt;" in md


def test_the_plot_survives_mathtext_in_a_rung_name():
    content = _content("r", "e")
    content["rungs"][0]["stage"] = r"$\undefinedmacro{$"
    assert plot(content)[:4] == b"\x89PNG"
