"""The offline gate checks the statistics each arm normalises with in its deployed path against the
processor's train-split ones (issue 9: a wrong-split normaliser is the dataset/processor owner's)."""

from __future__ import annotations

import numpy as np
import pytest

from ilgate.efficacy.perturb import WrongSplitStats, all_split_stats
from ilgate.gates import GATES
from ilgate.gates.offline import normalization_problems

from .timing_world import context, world

pytestmark = pytest.mark.sim
OFFLINE = "frames = 16\ntrace_frames = 4"


def test_a_checkpoint_normalises_with_its_processors_statistics():
    w = world()
    have = w.chunked.normalization()
    assert set(have) == set(w.processor.stats)
    for key, st in w.processor.stats.items():
        assert np.allclose(have[key]["mean"], st.mean, rtol=1e-5, atol=1e-6)
        assert np.allclose(have[key]["std"], st.std, rtol=1e-5, atol=1e-6)
    assert normalization_problems(w.chunked, w.processor) == []


def test_statistics_of_every_episode_fail_the_offline_gate_as_an_integrity_problem():
    w = world()
    wrong = WrongSplitStats(w.chunked, w.processor, all_split_stats(w.release, w.release_path, w.processor))
    problems = normalization_problems(wrong, w.processor)
    assert problems and all(
        w.chunked.manifest.checkpoint_id in p and "train-split statistics" in p for p in problems
    )
    assert any("normalises observation.state with a mean" in p for p in problems)
    run = GATES["offline"].run(context("offline", OFFLINE, candidate=wrong))
    result = getattr(run, "result", run)  # the offline gate returns its GateResult alone
    assert str(result.status) == "fail" and result.metrics["integrity_problems"] == len(problems)
    clean = GATES["offline"].run(context("offline", OFFLINE, candidate=w.chunked))
    assert getattr(clean, "result", clean).metrics["integrity_problems"] == 0


def test_a_checkpoint_that_does_not_normalise_a_feature_is_named():
    w = world()

    class Missing:
        manifest = w.chunked.manifest

        def normalization(self):
            return {k: v for k, v in w.chunked.normalization().items() if k != "action"}

    assert normalization_problems(Missing(), w.processor) == [
        f"checkpoint {w.chunked.manifest.checkpoint_id} does not normalise action "
        f"(processor {w.processor.processor_id} does)"]


def test_a_baseline_trained_on_another_release_is_held_to_its_own_processor(tmp_path):
    # A DAgger round's baseline is the previous checkpoint, trained on the parent release: its
    # normaliser is its own processor's, not the candidate's (which saw more data). Checked against
    # the candidate's processor it differs (the false integrity failure this guards against);
    # against its own it is clean, and the offline gate passes it.
    from ilgate.policies.checkpoint import load_checkpoint
    from ilgate.processor import freeze_processor
    from ilgate.release.freeze import FreezeOptions, freeze_dataset
    from ilgate.release.splits import SplitRequest
    from ilgate.train.loop import train

    from .timing_world import ACT_TINY, TRAIN_TINY

    w = world()
    other = freeze_dataset(w.ws, w.release_path, FreezeOptions(split=SplitRequest(split_by=("operator",))))
    assert other.release_id != w.release.release_id
    proc = freeze_processor(w.ws, other.release_id)
    m = train(w.ws, "bc", other.release_id, proc.processor_id, {"policy": ACT_TINY, "train": TRAIN_TINY},
              progress=False)
    baseline = load_checkpoint(w.ws, m.checkpoint_id)
    assert normalization_problems(baseline, w.processor)  # another split's statistics
    assert normalization_problems(baseline, proc) == []
    run = GATES["offline"].run(context("offline", OFFLINE, candidate=w.chunked, baseline=baseline))
    result = getattr(run, "result", run)
    assert result.metrics["integrity_problems"] == 0, result.reason
    # and a baseline whose own normaliser is wrong is still caught, named by its own processor
    wrong = WrongSplitStats(baseline, proc, all_split_stats(other, w.release_path, proc))
    run = GATES["offline"].run(context("offline", OFFLINE, candidate=w.chunked, baseline=wrong))
    result = getattr(run, "result", run)
    assert str(result.status) == "fail" and result.metrics["integrity_problems"] > 0
    assert proc.processor_id in result.reason
