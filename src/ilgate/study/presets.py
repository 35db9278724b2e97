"""How the window study trains its cells: ilgate's defaults, and seed 000's own settings.

A preset fixes everything about a cell but the stage, the window W and the training seed: the
model size (the fields every window stage shares), the optimiser, the budget and what happens
at each validation. The study's report names the preset of every column.
"""

from __future__ import annotations

from typing import Any

from pydantic import Field

from ilgate.errors import UsageError
from ilgate.train.fit import ValSchedule
from ilgate.verdicts import Frozen


class Preset(Frozen):
    """One training recipe for every (stage, W, seed) cell."""

    name: str
    source: str = Field(description="where the settings come from, in words (the report prints it)")
    model: dict[str, Any] = Field(description="policy fields for every window stage; each takes its own")
    train: dict[str, Any] = Field(description="TrainConfig fields over the window stages' defaults")
    steps: int | None = Field(description="a fixed budget in optimizer steps; None: max_epochs epochs")
    max_epochs: int | None = Field(description="epochs of the train split when steps is None")
    val_per_epoch: bool = Field(description="validate once an epoch (else ten times over the budget)")
    monitor: str = Field(description="the val loss component that selects weights, stops and cuts the lr")
    stop_patience: int | None = Field(
        description="validations without a new best before stopping; None: never"
    )
    lr_patience: int | None = Field(
        description="validations without a new best before the lr is cut; None: fixed"
    )
    lr_factor: float = Field(0.1, description="lr multiplier at a plateau")

    def schedule(self) -> ValSchedule:
        return ValSchedule(monitor=self.monitor, stop_patience=self.stop_patience,
                           lr_patience=self.lr_patience, lr_factor=self.lr_factor)

    def budget(self, train_frames: int, batch_size: int, steps: int | None) -> tuple[int, int]:
        """(optimizer steps, steps between validations) for a train split of ``train_frames``.

        ``steps`` (the study's --steps) replaces a fixed budget, and caps an epoch budget.
        """
        # EpochSampler drops the last partial batch.
        per_epoch = max(train_frames // min(batch_size, train_frames), 1)
        if self.steps is not None:
            total = steps or self.steps
        else:
            total = self.max_epochs * per_epoch
            total = min(total, steps) if steps else total
        every = per_epoch if self.val_per_epoch else max(total // 10, 1)
        return total, min(every, total)


ILGATE = Preset(
    name="ilgate",
    source="ilgate's window-rung defaults: d_model 128, 2 layers, 4 heads, latent 128; AdamW lr 1e-3, weight "
    "decay 1e-4, batch 64, gradient clip 1.0; a fixed 600 steps, validated ten times; the weights of the "
    "best val action MSE",
    model={},
    train={"batch_size": 64},
    steps=600,
    max_epochs=None,
    val_per_epoch=False,
    monitor="action_mse",
    stop_patience=None,
    lr_patience=None,
)

SEED000 = Preset(
    name="seed000",
    source="seed 000 §4.1 and Table 1: latent 256 (transformer width 256), 4 layers, 4 heads; AdamW lr 1e-4, "
           "weight decay 1e-5, batch 32, gradient clip 1.0; up to 100 epochs, validated every epoch, early "
           "stopping (patience 20 epochs) and a plateau lr scheduler on the val loss (the composite loss for "
           "latent_forecast). The seed gives neither the plateau factor nor its patience: torch's defaults, "
           "x0.1 after 10 epochs. The weights of the best val loss",
    model={"d_model": 256, "latent_dim": 256, "n_layers": 4, "n_heads": 4},
    train={"lr": 1e-4, "weight_decay": 1e-5, "batch_size": 32, "grad_clip_norm": 1.0},
    steps=None, max_epochs=100, val_per_epoch=True, monitor="loss", stop_patience=20, lr_patience=10)

PRESETS: dict[str, Preset] = {p.name: p for p in (ILGATE, SEED000)}

# Seed 000's Table 2, RoboMimic Square: W -> (latent forecast, BC) test action MSE.
SEED_SQUARE = {
    1: (0.139408, 0.162013),
    8: (0.142312, 0.193462),
    32: (0.139927, 0.195074),
    64: (0.140046, 0.191729),
}


def preset(name: str) -> Preset:
    if name not in PRESETS:
        raise UsageError(f"unknown preset {name!r}; choose from {', '.join(PRESETS)}")
    return PRESETS[name]
