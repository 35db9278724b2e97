"""Window-study cells on hand-made episodes: the real stages and the real loop, no release.

The layout feeds one observation column and one action column through a mean 0 / std 1
normaliser (exactly the identity in float32), so the networks see the episodes as written.
"""

import numpy as np

from ilgate.policies.base import FeatureLayout
from ilgate.release.frames import EpisodeArrays
from ilgate.study import train_and_score

OBS, ACT = "observation.state", "action"


def layout(obs_dim: int, action_dim: int) -> FeatureLayout:
    return FeatureLayout(
        state_key=OBS,
        env_state_key=None,
        action_key=ACT,
        observation_keys=(OBS,),
        dims={OBS: obs_dim, ACT: action_dim},
        normalization={OBS: "mean_std", ACT: "mean_std"},
        fps=20,
    )


def identity_stats(obs_dim: int, action_dim: int) -> dict:
    return {name: {"mean": np.zeros(d, np.float32), "std": np.ones(d, np.float32)}
            for name, d in ((OBS, obs_dim), (ACT, action_dim))}


def arrays(episodes) -> EpisodeArrays:
    """[(obs (T, D), actions (T, A)), ...] as one split's frames."""
    lengths = np.array([len(o) for o, _ in episodes], dtype=np.int64)
    return EpisodeArrays(
        columns={
            OBS: np.concatenate([o for o, _ in episodes]).astype(np.float32),
            ACT: np.concatenate([a for _, a in episodes]).astype(np.float32),
        },
        starts=np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64),
        lengths=lengths,
        episode_index=np.arange(len(episodes), dtype=np.int64),
    )


def cell(stage: str, train, val, test, window: int, *, steps: int, seed: int, model: dict,
         batch_size: int = 64) -> dict:
    """One study cell trained on ``train``, selected on ``val``, scored on ``test``."""
    D, A = train[0][0].shape[1], train[0][1].shape[1]
    data = {"train": arrays(train), "val": arrays(val), "test": arrays(test)}
    return train_and_score(stage, window, seed, layout(D, A), identity_stats(D, A), data, steps=steps,
                           batch_size=batch_size, model=model)
