"""Studies over a frozen release. `ilgate study window`: seed 000's window study, and more.

Seed 000 claims latent forecasting keeps its test action MSE flat as the observation window W
grows while BC degrades (its Table 2; on Square −14 % at W = 1). The study trains each
(preset, stage, W, training seed) cell on the release's train split, selects its weights on
val, scores test in normalised and raw units, optionally rolls the cell out through the
simulation gate, and tabulates means with Student-t intervals across training seeds, success
with Wilson intervals, and where the two disagree.

- `presets`: ilgate's defaults and seed 000's settings (`--preset seed000`)
- `cell`: one cell trained through `ilgate.train.fit.fit` and scored on test
- `closed_loop`: a cell's weights as a checkpoint, rolled out by the simulation gate
- `table`: the cells grouped into the table, with intervals and disagreements
- `report`: study.md and study.png
- `window`: `run_window_study`, which runs them all
"""

from __future__ import annotations

from ilgate.errors import UsageError
from ilgate.study.cell import STAGES, score_split, train_and_score, train_cell
from ilgate.study.presets import ILGATE, PRESETS, SEED000, Preset
from ilgate.study.window import run_window_study


def parse_ints(text: str, what: str) -> list[int]:
    try:
        return [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise UsageError(f"{what} must be comma-separated integers, got {text!r}") from None


def parse_names(text: str) -> list[str]:
    return [s.strip() for s in text.split(",") if s.strip()]


__all__ = [
    "ILGATE",
    "PRESETS",
    "SEED000",
    "STAGES",
    "Preset",
    "parse_ints",
    "parse_names",
    "run_window_study",
    "score_split",
    "train_and_score",
    "train_cell",
]
