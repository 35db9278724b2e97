"""Cameras: which streams a task records, at what size, and the offscreen renderer that draws them.

``--cameras agentview:84x84,robot0_eye_in_hand`` names robosuite cameras (the model's own
``<camera>`` elements) and their size (height x width; default 84x84). Each becomes a dataset
feature ``observation.images.<name>`` of (H, W, 3) uint8 frames, upright (row 0 is the top of
the image, as a person sees it; robosuite's own camera observations are flipped vertically).

Rendering runs on MuJoCo's offscreen context: EGL (``MUJOCO_GL=egl``), which on a machine with
no GPU is Mesa's software rasteriser (llvmpipe). On these 2-core machines one 84x84 frame of the
Lift scene costs tens of milliseconds, several times the physics of a control step, so a frame is
drawn once per control tick and only for the cameras asked for (``benchmarks/bench_cameras.py``
measures it). The renderer is :class:`mujoco.Renderer` itself; nothing else draws frames, so the
frames a gate feeds a policy are drawn exactly as the collected ones were.
"""

from __future__ import annotations

import os
import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ilgate.errors import UsageError
from ilgate.release.manifest import CameraCard

IMAGE_PREFIX = "observation.images."
DEFAULT_HEIGHT = DEFAULT_WIDTH = 84
# One frame at most this many pixels: 1024 x 1024 x 3 bytes is 3 MiB a frame, ~0.6 GB an episode of
# 200 ticks before encoding; beyond it an episode's frames no longer fit comfortably in memory.
MAX_PIXELS = 1024 * 1024
RENDER_SAMPLES = 0  # multisample anti-aliasing of the offscreen buffer (recorded in the task card)
# What each of robosuite's stock cameras looks at (the task card says it in words).
SEES = {
    "agentview": "the table, the object and the arm from in front of the robot, looking down",
    "robot0_eye_in_hand": "the gripper's fingers and what lies between them, from the wrist",
    "frontview": "the whole scene from the front, at table height",
    "birdview": "the table from above",
    "sideview": "the scene from the robot's side",
    "robot0_robotview": "the workspace from behind the robot's base",
}
_SPEC = re.compile(r"^(?P<name>[A-Za-z0-9_.\-]+)(?::(?P<h>-?\d+)x(?P<w>-?\d+))?$")


@dataclass(frozen=True)
class CameraSpec:
    name: str
    height: int = DEFAULT_HEIGHT
    width: int = DEFAULT_WIDTH

    @property
    def key(self) -> str:
        return IMAGE_PREFIX + self.name


def image_key(name: str) -> str:
    return IMAGE_PREFIX + name


def parse_cameras(text: str | Sequence[str] | None) -> list[CameraSpec]:
    """``NAME[:HxW],…`` (or a list of such items) as camera specs; a usage error names the bad item."""
    if text is None:
        return []
    items = [t.strip() for t in (text.split(",") if isinstance(text, str) else text)]
    specs: list[CameraSpec] = []
    for item in items:
        if not item:
            raise UsageError("--cameras: an empty camera name; write NAME[:HxW],… e.g. agentview:84x84")
        m = _SPEC.match(item)
        if m is None:
            raise UsageError(f"--cameras: {item!r} is not NAME[:HxW] (e.g. agentview:84x84)")
        h = int(m["h"]) if m["h"] is not None else DEFAULT_HEIGHT
        w = int(m["w"]) if m["w"] is not None else DEFAULT_WIDTH
        check_size(m["name"], h, w)
        if any(s.name == m["name"] for s in specs):
            raise UsageError(f"--cameras: camera {m['name']!r} is named twice")
        specs.append(CameraSpec(m["name"], h, w))
    return specs


def check_size(name: str, height: int, width: int) -> None:
    if height < 1 or width < 1:
        raise UsageError(f"--cameras: camera {name!r}: resolution must be positive, got {height}x{width}")
    if height * width > MAX_PIXELS:
        raise UsageError(
            f"--cameras: camera {name!r}: {height}x{width} is {height * width:,} pixels a frame, "
            f"more than the {MAX_PIXELS:,} an episode's frames can hold in memory"
        )
    if height % 2 or width % 2:
        # The video codec stores colour at half resolution (yuv420p): odd sizes cannot be encoded.
        raise UsageError(
            f"--cameras: camera {name!r}: {height}x{width} has an odd side; the video "
            "encoder (yuv420p) needs even heights and widths"
        )


def camera_cards(specs: Sequence[CameraSpec]) -> list[CameraCard]:
    return [
        CameraCard(
            name=s.name,
            key=s.key,
            height=s.height,
            width=s.width,
            sees=SEES.get(s.name, ""),
            encoding={"renderer": "mujoco", "render_samples": str(RENDER_SAMPLES)},
        )
        for s in specs
    ]


def specs_of(cards: Sequence[CameraCard]) -> list[CameraSpec]:
    return [CameraSpec(c.name, c.height, c.width) for c in cards]


def model_cameras(model) -> list[str]:
    import mujoco

    return [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(model.ncam)]


def check_names(model, specs: Sequence[CameraSpec]) -> None:
    """Refuse a camera the model does not have, listing the ones it has (no GL context needed)."""
    known = model_cameras(model)
    for s in specs:
        if s.name not in known:
            raise UsageError(
                f"--cameras: the environment has no camera {s.name!r}; it has "
                f"{', '.join(n for n in known if n) or 'none'}"
            )


class CameraRenderer:
    """Offscreen frames of ``specs`` from one MuJoCo model: ``render(data) -> {key: (H, W, 3) uint8}``.

    One ``mujoco.Renderer`` per distinct size; the model's offscreen buffer is enlarged when a
    camera asks for more than it holds. Close it explicitly (mujoco's EGL context otherwise
    complains from ``__del__`` at interpreter exit)."""

    def __init__(self, model, specs: Sequence[CameraSpec]):
        import mujoco

        os.environ.setdefault("MUJOCO_GL", "egl")
        self.specs = list(specs)
        check_names(model, self.specs)
        # The offscreen buffer is exactly as large as the largest camera and has no multisampling:
        # llvmpipe resolves and reads back the whole buffer every frame, so robosuite's 640x480
        # with 4 samples costs ~2x the frame itself at 84x84 (measured in bench_cameras.py).
        vis = model.vis.global_
        vis.offheight = max(s.height for s in self.specs)
        vis.offwidth = max(s.width for s in self.specs)
        model.vis.quality.offsamples = RENDER_SAMPLES
        self._renderers: dict[tuple[int, int], mujoco.Renderer] = {}
        try:
            for s in self.specs:
                if (s.height, s.width) not in self._renderers:
                    self._renderers[(s.height, s.width)] = mujoco.Renderer(model, s.height, s.width)
        except Exception as exc:  # no GL context: EGL/OSMesa missing (the message says which)
            self.close()
            raise UsageError(
                f"cannot render offscreen (MUJOCO_GL={os.environ.get('MUJOCO_GL')}): "
                f"{' '.join(str(exc).split())[:200]}"
            ) from exc

    def render(self, data) -> dict[str, np.ndarray]:
        out = {}
        for s in self.specs:
            r = self._renderers[(s.height, s.width)]
            r.update_scene(data, camera=s.name)
            out[s.key] = r.render().copy()  # (H, W, 3) uint8, upright; the buffer is reused
        return out

    def close(self) -> None:
        for r in self._renderers.values():
            r.close()
        self._renderers = {}


__all__ = [
    "DEFAULT_HEIGHT",
    "DEFAULT_WIDTH",
    "IMAGE_PREFIX",
    "MAX_PIXELS",
    "RENDER_SAMPLES",
    "SEES",
    "CameraRenderer",
    "CameraSpec",
    "camera_cards",
    "check_names",
    "check_size",
    "image_key",
    "model_cameras",
    "parse_cameras",
    "specs_of",
]
