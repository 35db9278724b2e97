"""A study cell: weights chosen on val, test scored once; the presets' budgets and schedules."""

import numpy as np
import pytest

from ilgate.study import ILGATE, SEED000, train_cell
from ilgate.study.presets import preset

from ..policies.test_window_bc import lagged_task
from ..policies.windows import arrays, identity_stats, layout

D, A = 5, 3
MODEL = dict(d_model=16, n_layers=1, n_heads=2, latent_dim=8, dropout=0.0)


def _data(train, val, test):
    return {"train": arrays(train), "val": arrays(val), "test": arrays(test)}


@pytest.mark.parametrize("stage", ["window_mlp", "window_bc", "latent_forecast"])
def test_weights_are_chosen_on_val_and_test_chooses_nothing(stage):
    rng = np.random.default_rng(0)
    train, val, test, other_test = (lagged_task(n, rng) for n in (8, 3, 3, 3))
    kw = dict(preset=ILGATE, steps=60, model=MODEL)
    cell = train_cell(stage, 3, 0, layout(D, A), identity_stats(D, A), _data(train, val, test), **kw)
    rec, val_curve = cell.record, cell.curves.val
    best = int(np.argmin(val_curve.values["action_mse"]))
    assert (
        rec["best_step"] == val_curve.step[best]
        and rec["val_monitor"] == val_curve.values["action_mse"][best]
    )
    assert val_curve.step == [6 * i for i in range(1, 11)]  # ten validations over the budget
    # Another test split changes the score and nothing about the selection.
    again = train_cell(
        stage, 3, 0, layout(D, A), identity_stats(D, A), _data(train, val, other_test), **kw
    ).record
    assert (again["best_step"], again["val_monitor"]) == (rec["best_step"], rec["val_monitor"])
    assert again["action_mse"] != rec["action_mse"]
    assert np.isclose(np.mean(rec["action_mse_dims"]), rec["action_mse"])
    # identity normaliser: raw units are the normalised ones
    assert np.allclose(rec["action_mse_raw_dims"], rec["action_mse_dims"], rtol=1e-5)


def test_seed000_validates_every_epoch_stops_early_and_cuts_the_lr():
    rng = np.random.default_rng(1)
    train, val, test = lagged_task(8, rng, T=20), lagged_task(2, rng, T=20), lagged_task(2, rng, T=20)
    eager = SEED000.model_copy(update={"stop_patience": 3, "lr_patience": 1, "max_epochs": 400})
    cell = train_cell("window_bc", 1, 0, layout(D, A), identity_stats(D, A), _data(train, val, test),
                      preset=eager, model=MODEL)
    rec = cell.record
    per_epoch = 160 // 32
    assert (
        rec["val_every"] == per_epoch and rec["budget_steps"] == 400 * per_epoch and rec["batch_size"] == 32
    )
    # W = 1 cannot predict a lagged action: val stops improving long before 400 epochs.
    assert rec["stopped_early"] and rec["steps_run"] < rec["budget_steps"]
    assert rec["final_lr"] < 1e-4 and rec["monitor"] == "loss"
    steps = cell.curves.val.step
    assert steps == list(range(per_epoch, rec["steps_run"] + 1, per_epoch))
    assert rec["best_step"] == steps[-4]  # patience 3: three validations without a new best, then stop


def test_budgets():
    assert ILGATE.budget(1000, 64, None) == (600, 60)
    assert ILGATE.budget(1000, 64, 50) == (50, 5)
    assert SEED000.budget(1000, 32, None) == (100 * 31, 31)
    assert SEED000.budget(1000, 32, 200) == (200, 31)  # --steps caps the epochs
    assert SEED000.budget(10, 32, None) == (100, 1)  # a split smaller than a batch: one batch an epoch
    with pytest.raises(Exception, match="unknown preset 'x'; choose from ilgate, seed000"):
        preset("x")
