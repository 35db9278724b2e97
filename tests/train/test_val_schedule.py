"""fit's validation schedule: early stopping and a plateau lr cut on one val metric (seed 000 §4.1)."""

import pytest
import torch

from ilgate.errors import ConfigError
from ilgate.train.config import train_config
from ilgate.train.fit import ValSchedule, fit


class Scripted:
    """A policy whose val loss follows a script (one value per validation); train loss is real."""

    def __init__(self, val_losses):
        self.module = torch.nn.Linear(1, 1)
        self.val_losses, self.calls = list(val_losses), 0

    def loss(self, batch):
        out = self.module(batch).pow(2).mean()
        if self.module.training:
            return out, {"loss": float(out)}
        value = self.val_losses[min(self.calls, len(self.val_losses) - 1)]
        self.calls += 1
        return out, {"loss": value, "action_mse": value}


class Source:
    def __len__(self):
        return 8

    def batch(self, idx):
        return torch.ones(len(idx), 1)


def _run(val_losses, schedule, steps=20):
    policy = Scripted(val_losses)
    tcfg = train_config({"steps": steps, "batch_size": 8, "val_every": 1, "val_max_frames": 8}, {})
    opt = torch.optim.SGD(policy.module.parameters(), lr=1.0)
    return list(fit(policy, opt, Source(), Source(), tcfg, seed=0, schedule=schedule))


def test_early_stopping_counts_validations_without_a_new_best():
    steps = _run([3, 2, 2.5, 2.1, 1.9, 2.2, 2.3, 2.4], ValSchedule(monitor="loss", stop_patience=3))
    assert [s.improved for s in steps] == [True, True, False, False, True, False, False, False]
    assert steps[-1].step == 8 and steps[-1].stop and not any(s.stop for s in steps[:-1])


def test_plateau_cuts_the_lr_after_its_patience():
    steps = _run([3, 2, 2, 2, 2, 2], ValSchedule(monitor="action_mse", lr_patience=2, lr_factor=0.5), steps=6)
    assert [s.lr for s in steps] == [1.0, 1.0, 1.0, 1.0, 0.5, 0.5]
    assert not any(s.stop for s in steps)


def test_without_a_schedule_nothing_changes():
    steps = _run([3, 2, 1], None, steps=3)
    assert [(s.improved, s.stop, s.lr) for s in steps] == [(False, False, 1.0)] * 3


def test_schedule_errors_name_the_rule_and_the_value():
    with pytest.raises(ConfigError, match="stop_patience must be >= 1 validations, got 0"):
        ValSchedule(stop_patience=0)
    with pytest.raises(ConfigError, match="monitors val 'kl', which this stage does not report; it reports "
                                          "action_mse, loss"):
        _run([1], ValSchedule(monitor="kl"), steps=1)
