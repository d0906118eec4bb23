"""Drawing the arms into an RGB array (no display needed); ``human`` mode shows it with matplotlib.

Without a display (no ``DISPLAY``, so matplotlib runs its non-interactive ``agg`` backend),
``human`` mode warns once, at the first frame, that nothing is shown, and then draws nothing:
a training script left in ``human`` mode on a server keeps running. For frames use
``rgb_array``; for a movie, ``robosync render --out arms.gif``.
"""

from __future__ import annotations

import os

import gymnasium
import numpy as np

PALETTE = np.array([
    (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
    (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207),
], dtype=np.uint8)  # fmt: skip
TARGET = np.array((170, 170, 170), dtype=np.uint8)


def link_points(q: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """``(r, n + 1, 2)``: the base, every joint after it and the tip of ``r`` arms of ``n`` links, in
    metres (x right, y up; q = 0 hangs down), from joint angles ``q`` (r, n) and link lengths (r, n)."""
    th = np.cumsum(q, axis=1)  # absolute link angles
    steps = lengths[:, :, None] * np.stack([np.sin(th), -np.cos(th)], -1)
    return np.concatenate([np.zeros((len(q), 1, 2)), np.cumsum(steps, axis=1)], axis=1)


def _segment(img: np.ndarray, a: np.ndarray, b: np.ndarray, width: float, color: np.ndarray) -> None:
    h, w, _ = img.shape
    lo = np.floor(np.minimum(a, b) - width).astype(int).clip(0, [w - 1, h - 1])
    hi = np.ceil(np.maximum(a, b) + width).astype(int).clip(0, [w - 1, h - 1])
    xs, ys = np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1))
    p = np.stack([xs, ys], -1) + 0.5
    ab = b - a
    s = np.clip(((p - a) @ ab) / max(ab @ ab, 1e-12), 0.0, 1.0)
    d = np.linalg.norm(p - (a + s[..., None] * ab), axis=-1)
    mask = d <= width
    img[ys[mask], xs[mask]] = color


def draw(q: np.ndarray, q_target: np.ndarray, lengths: np.ndarray, size: int = 400) -> np.ndarray:
    """An ``(size, size, 3)`` uint8 frame: every arm (joint angles ``q`` (r, n), link lengths (r, n))
    overlaid on one base, the target pose y_d (n,) in grey."""
    img = np.full((size, size, 3), 255, dtype=np.uint8)
    reach = float(np.max(lengths.sum(axis=1))) * 1.1
    scale = size / (2 * reach)
    n = q.shape[1]

    def to_px(pts):
        return np.stack([size / 2 + pts[..., 0] * scale, size / 2 - pts[..., 1] * scale], -1)

    target = to_px(link_points(q_target[None], lengths[:1]))[0]
    for k in range(n):
        _segment(img, target[k], target[k + 1], size / 40, TARGET)
    arms = to_px(link_points(q, lengths))
    for i, pts in enumerate(arms):
        for k in range(n):
            _segment(img, pts[k], pts[k + 1], size / 130, PALETTE[i % len(PALETTE)])
    _segment(img, arms[0, 0] - (size / 50, 0), arms[0, 0] + (size / 50, 0), size / 100, np.zeros(3, np.uint8))
    return img


NON_INTERACTIVE_BACKENDS = ("agg", "cairo", "pdf", "pgf", "ps", "svg", "template")
"""matplotlib backends that draw into files, not windows"""


def no_display_reason() -> str | None:
    """Why matplotlib cannot open a window here (None if it can)."""
    import matplotlib
    import matplotlib.pyplot  # noqa: F401  (resolves the automatic backend choice)

    backend = matplotlib.get_backend().lower()
    if backend not in NON_INTERACTIVE_BACKENDS:
        return None
    unset = not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return f"matplotlib's backend is {backend!r}" + (", DISPLAY is not set" if unset else "")


class HumanViewer:
    """A matplotlib window updated with each frame (needs a display)."""

    def __init__(self):
        import matplotlib.pyplot as plt

        self._plt = plt
        self._fig, ax = plt.subplots(figsize=(5, 5))
        ax.set_axis_off()
        self._im = None
        self._ax = ax

    def show(self, frame: np.ndarray, fps: float) -> None:
        if self._im is None:
            self._im = self._ax.imshow(frame)
        else:
            self._im.set_data(frame)
        self._plt.pause(1.0 / fps)

    def close(self) -> None:
        self._plt.close(self._fig)


RENDER_FPS = 50
RENDER_MODES = ("human", "rgb_array")


class Renderer:
    """An env's ``render()`` and ``close()``: every arm and the target pose of a simulator, as an
    ``rgb_array`` frame or in a ``human`` window (opened on the first frame; without a display,
    one warning and nothing drawn)."""

    def __init__(self, render_mode: str | None):
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise ValueError(f"unknown render_mode {render_mode!r}; valid: None, 'human', 'rgb_array'")
        self.render_mode = render_mode
        self._viewer = None

    def render(self, sim):
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' or 'human'")
            return None
        if self.render_mode == "human" and self._viewer is None:
            self._viewer = self._open_viewer()
        if self._viewer is False:  # human mode without a display: warned once, nothing to draw on
            return None
        lengths = np.array([r.link_lengths for r in sim.robots])
        frame = draw(sim.x[:, : sim.n_joints], sim.ref[0], lengths)
        if self.render_mode == "rgb_array":
            return frame
        self._viewer.show(frame, RENDER_FPS)
        return None

    @staticmethod
    def _open_viewer():
        """A HumanViewer, or False (after one warning) where there is no display."""
        reason = no_display_reason()
        if reason is None:
            return HumanViewer()
        gymnasium.logger.warn(
            f"render_mode='human' has no display to draw on ({reason}): nothing is shown; use "
            "render_mode='rgb_array' for frames or `robosync render --out arms.gif` for a movie"
        )
        return False

    def close(self) -> None:
        if self._viewer:
            self._viewer.close()
        self._viewer = None
