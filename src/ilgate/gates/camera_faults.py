"""Camera faults for the delay_drop gate: the image a policy is shown is not the one just taken.

A camera pipeline fails in ways the state never does, and each is injected in the *sensor*, between
the simulator and the plant, so the chunk executor, its rules and the invariant monitor run
unchanged (the fault changes what the policy sees, never what the executor accepts):

    stale  every frame arrives ``stale_steps`` control ticks late: the image is older than the
           state beside it (a camera's exposure, encode and transport latency). Before the
           episode has that many frames, its first frame stands in.
    drop   each tick's new frame is lost with probability ``drop_rate``; the last frame that did
           arrive stays in the observation (what a driver's latest-frame buffer serves).
    swap   the cameras arrive in the wrong order: each camera's key carries the next camera's
           frame (rotated by one). It needs two cameras of one size; with fewer it does not apply.

The draws of episode seed s come from ``default_rng([s, CAMERA_STREAM])``, so every checkpoint
meets the same lost frames on the same seeds. Success is the simulator's, on the true state.
"""

from __future__ import annotations

import dataclasses
from collections import deque
from collections.abc import Sequence
from typing import Any

import numpy as np

from ilgate.errors import ConfigError

FAULTS = ("stale", "drop", "swap")
CAMERA_STREAM = 0xCA3


def applicable(fault: str, shapes: dict[str, tuple[int, ...]]) -> str | None:
    """None if ``fault`` can be injected on cameras of ``shapes``, else why not."""
    if fault not in FAULTS:
        raise ConfigError(f"unknown camera fault {fault!r}; choose from {', '.join(FAULTS)}")
    if not shapes:
        return "the checkpoint reads no camera"
    if fault == "swap" and (len(shapes) < 2 or len(set(shapes.values())) != 1):
        return "swapping cameras needs two or more cameras of one size"
    return None


class CameraFaultEnv:
    """``env`` (a SimEnv) whose observations carry faulty camera frames; everything else passes."""

    def __init__(self, env, fault: str, keys: Sequence[str], seed: int, *, stale_steps: int = 4,
                 drop_rate: float = 0.25):
        if fault not in FAULTS:
            raise ConfigError(f"unknown camera fault {fault!r}; choose from {', '.join(FAULTS)}")
        self.env, self.fault, self.keys = env, fault, list(keys)
        self.stale_steps, self.drop_rate = int(stale_steps), float(drop_rate)
        self.rng = np.random.default_rng([int(seed), CAMERA_STREAM])
        self._past: deque[dict[str, np.ndarray]] = deque(maxlen=self.stale_steps + 1)
        self._held: dict[str, np.ndarray] = {}
        self.lost = 0  # frames the drop fault withheld this episode
        self.shown = 0  # frames the policy was shown

    def __getattr__(self, name: str) -> Any:
        return getattr(self.env, name)

    def reset(self, seed: int | None = None) -> dict[str, np.ndarray]:
        self._past.clear()
        self._held, self.lost, self.shown = {}, 0, 0
        return self._faulty(self.env.reset(seed), first=True)

    def step(self, action):
        r = self.env.step(action)
        return dataclasses.replace(r, obs=self._faulty(r.obs, first=False))

    def _faulty(self, obs: dict[str, np.ndarray], first: bool) -> dict[str, np.ndarray]:
        frames = {k: obs[k] for k in self.keys}
        out = dict(obs)
        self.shown += 1
        if self.fault == "stale":
            self._past.append(frames)
            out.update(self._past[0])  # the oldest kept: stale_steps ticks ago (or the first frame)
        elif self.fault == "drop":
            if first or self.rng.random() >= self.drop_rate:
                self._held = frames
            else:
                self.lost += 1
            out.update(self._held)
        else:  # swap
            for i, k in enumerate(self.keys):
                out[k] = frames[self.keys[(i + 1) % len(self.keys)]]
        return out


def cell_name(fault: str, stale_steps: int, drop_rate: float) -> str:
    if fault == "stale":
        return f"camera_stale{stale_steps}"
    if fault == "drop":
        return f"camera_drop{round(drop_rate * 100):02d}"
    return "camera_swap"


__all__ = ["CAMERA_STREAM", "FAULTS", "CameraFaultEnv", "applicable", "cell_name"]
