"""A perturbation around a conditioned checkpoint keeps the instruction, and told a new one
keeps the perturbation (the simulation gate's steerability tells the perturbed policy each label)."""

from __future__ import annotations

import numpy as np

from ilgate.efficacy.perturb import ScaledActions
from ilgate.gates.base import conditioned
from ilgate.policies.base import Instruction, InstructionKind


class Told:
    """A stand-in conditioned policy: its chunk is the index of the label it was told."""

    conditioned = True
    manifest = None

    def __init__(self, label: str | None = None):
        self.label = label

    def labels(self):
        return ("a", "b")

    def label_group(self):
        return "operator"

    def instruction_source(self):
        return None if self.label is None else f"label {self.label!r}"

    def instructed(self, instruction):
        return Told(instruction.label)

    def reset(self):
        pass

    def predict_chunk(self, history):
        return np.full((2, 3), float(self.labels().index(self.label)))


def test_a_perturbed_conditioned_policy_is_told_through_the_perturbation():
    wrapped = ScaledActions(Told(), factor=2.0)
    assert conditioned(wrapped)
    assert wrapped.labels() == ("a", "b") and wrapped.label_group() == "operator"
    told = wrapped.instructed(Instruction(InstructionKind.LABEL, label="b"))
    assert type(told) is ScaledActions and told.inner.label == "b" and wrapped.inner.label is None
    assert told.instruction_source() == "label 'b'"
    np.testing.assert_array_equal(told.predict_chunk([{}]), np.full((2, 3), 2.0))  # 1.0 scaled by 2


def test_a_stand_in_policy_is_not_conditioned():
    assert not conditioned(object())
