"""Observation history for learned policies that read positions only: the last ``k`` frames of a slot's
observation, stacked, so that an MLP sees how the measurements (and, in the gains env, the innovations)
moved, not one frame.

A frame is whatever one slot observes at one step: the torque features of ``agents.learned.TorqueView``
(measured error, filtered velocity, reference, disagreements) or the gains env's per-robot observation
(``agents.schedule``: tracking error, estimated velocity, innovation RMS, ...). :class:`FrameStack`
keeps the last ``k`` per env and robot and gives them newest first, ``(N, l, k * size)``: columns
``0 : size`` are the current frame, ``size : 2 size`` the one a step (torque) or a decision (gains)
earlier, and so on. An env that just reset has no past: its stack is its first frame repeated ``k``
times (as Atari's frame stack starts), so a stack never holds another episode's frames.

>>> import numpy as np
>>> stack = FrameStack(n_envs=1, n_robots=1, size=2, k=3)
>>> stack(np.array([[[1.0, 1.0]]]))[0, 0].tolist()
[1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
>>> stack(np.array([[[2.0, 2.0]]]))[0, 0].tolist()
[2.0, 2.0, 1.0, 1.0, 1.0, 1.0]

``robosync train --history k`` trains on stacks (``baselines.sb3.robot_vec_env(..., history=k)``) and saves
``k`` in ``args.json``, which the policies of ``agents.learned`` read to stack the same way in evaluation.
"""

from __future__ import annotations

import numpy as np


def stacked_size(size: int, k: int) -> int:
    """The width of a stack of ``k`` frames of ``size`` numbers (``k <= 1``: no stack, the frame itself)."""
    return int(size) * max(int(k), 1)


class FrameStack:
    """The last ``k`` frames ``(size,)`` of every robot of ``n_envs`` envs, newest first (module docstring).
    ``reset(envs)`` forgets the past of those envs: their next frame fills their stack."""

    def __init__(self, n_envs: int, n_robots: int, size: int, k: int):
        if int(k) < 1:
            raise ValueError(f"a frame stack holds k >= 1 frames, got k={k!r}")
        self.k, self.size = int(k), int(size)
        self.frames = np.zeros((n_envs, n_robots, self.k, self.size), dtype=np.float32)
        self.fresh = np.ones(n_envs, dtype=bool)

    def reset(self, envs=slice(None)) -> None:
        self.fresh[envs] = True

    def __call__(self, frames: np.ndarray, envs=None) -> np.ndarray:
        """Push ``frames`` (n, l, size), those of the envs of the mask ``envs`` (all when None), and return
        their stacks ``(n, l, k * size)`` float32; the other envs' stacks stay as they were."""
        sel = slice(None) if envs is None else np.flatnonzero(envs)
        frames = np.asarray(frames, dtype=np.float32)
        past = self.frames[sel]
        stack = np.concatenate([frames[:, :, None], past[:, :, :-1]], axis=2)
        fresh = self.fresh[sel]
        stack[fresh] = np.repeat(frames[fresh][:, :, None], self.k, axis=2)
        self.frames[sel] = stack
        self.fresh[sel] = False
        return stack.reshape(len(frames), frames.shape[1], self.k * self.size)


class StackedView:
    """A per-robot view (``agents.learned.TorqueView``: ``reset(envs)``, ``view(obs, envs)``, ``size``) whose
    frames are stacked ``k`` deep (:class:`FrameStack`); ``k = 1`` gives the view's own features.

    ``n_actions`` > 0: every frame also ends with the slot's action of the step before (what
    :meth:`acted` was last told, 0 after a reset): a controller knows the torque it commanded, and
    with it the stack tells the disturbance from the motion the torque itself caused."""

    def __init__(self, view, n_envs: int, n_robots: int, k: int, n_actions: int = 0):
        self.view, self.k, self.n_actions = view, int(k), int(n_actions)
        self.size = stacked_size(view.size + self.n_actions, k)
        self.stack = FrameStack(n_envs, n_robots, view.size + self.n_actions, k)
        self.last = np.zeros((n_envs, n_robots, self.n_actions), dtype=np.float32)

    @property
    def version(self) -> int:
        """The feature set of the view it stacks (``agents.learned.TorqueView.version``)."""
        return self.view.version

    def reset(self, envs=slice(None)) -> None:
        self.view.reset(envs)
        self.stack.reset(envs)
        self.last[envs] = 0.0

    def acted(self, actions: np.ndarray) -> None:
        """The actions ``(N, l, n_actions)`` of every env at this step (kept for the next frame)."""
        if self.n_actions:
            self.last[:] = actions

    def __call__(self, obs: np.ndarray, envs=None) -> np.ndarray:
        frames = self.view(obs, envs)
        if self.n_actions:
            sel = slice(None) if envs is None else np.flatnonzero(envs)
            frames = np.concatenate([frames, self.last[sel]], axis=-1)
        return frames if self.k == 1 else self.stack(frames, envs)
