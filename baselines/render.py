"""Write an animation of one episode: the arms, the target pose and the errors over time.

``robosync render --scenario paper --policy reference --out paper.gif`` runs one episode and
writes a GIF (Pillow, which matplotlib already needs) or, for an ``--out`` ending in ``.mp4``, an
MP4 (needs ``ffmpeg`` on the PATH). Each frame shows, on the left, the env's own
``render_mode="rgb_array"`` drawing (every arm overlaid on one base, the target pose ``y_d`` in
grey) and, on the right, the tracking and synchronization errors so far (RMS over the robots of
the env's ``infos``: ``tracking_error`` and ``sync_error``, log scale), with the time, whether
the controller is on and the scenario's fixed perturbation windows.

``--start``/``--stop`` choose the simulated window shown (the episode runs from 0 regardless),
``--speed`` how many simulated seconds a second of the movie shows. The output is written to a
temporary file and renamed at the end: an interrupted run leaves no half-written movie.
"""

from __future__ import annotations

import argparse
import io
import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
from tqdm import tqdm

from baselines.protocol.outputs import write_atomic
from baselines.protocol.policies import Blamed, blamed, env_for, load_policy
from envs import robosync_v0
from envs.robosync.episode import Perturbation

FORMATS = (".gif", ".mp4")
MAX_FRAMES = 3000
ERROR_FLOOR = 1e-6
"""[rad] lower edge of the error plot"""


def add_parser(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default="paper", help="preset name (default: paper)")
    p.add_argument("--policy", default="reference",
                   help="built-in name, package.module:factory or a run folder of robosync train (default: reference)")  # fmt: skip
    p.add_argument("--seed", type=int, default=0, help="episode seed (default 0)")
    p.add_argument("--n-robots", type=int, help="number of robots (default: the scenario's)")
    p.add_argument("--duration", type=float, help="episode length [s] (default: the scenario's)")
    p.add_argument("--start", type=float, default=0.0, help="first simulated time shown [s] (default 0)")
    p.add_argument("--stop", type=float, help="last simulated time shown [s] (default: the episode's end)")
    p.add_argument("--speed", type=float, default=1.0, help="simulated seconds per second of movie (default 1)")
    p.add_argument("--fps", type=float, default=20.0, help="frames per second of movie (default 20)")
    p.add_argument("--size", type=int, default=300, help="frame height in pixels; the width is twice it (default 300)")
    p.add_argument("--out", default="robosync.gif", help="output file, .gif or .mp4 (default: ./robosync.gif)")


def check_output(out: Path) -> str:
    """The format of ``out`` (its suffix); ValueError if it is none of ``FORMATS``, if its folder
    does not exist or cannot be written, or if MP4 is asked for without ffmpeg."""
    suffix = out.suffix.lower()
    if suffix not in FORMATS:
        raise ValueError(f"--out {out}: unknown movie format {out.suffix!r}; expected a file ending in .gif or .mp4")
    if not out.parent.is_dir():
        why = "is a file" if out.parent.exists() else "does not exist"
        raise ValueError(f"--out {out}: {out.parent} {why}; expected a file in an existing folder")
    if out.is_dir():
        raise ValueError(f"--out {out} is a folder; expected a file name ending in .gif or .mp4")
    probe = out.with_name(out.name + ".tmp")  # the temporary file the movie is written to, tried before the run
    try:
        probe.touch()
        probe.unlink()
    except OSError as exc:
        raise ValueError(
            f"--out {out}: cannot write there ({exc.strerror or exc}); expected a writable folder"
        ) from None
    if suffix == ".mp4" and shutil.which("ffmpeg") is None:
        raise ValueError(f"--out {out}: writing .mp4 needs ffmpeg on the PATH, which is missing; write a .gif instead")
    return suffix


def frame_times(start: float, stop: float, speed: float, fps: float) -> np.ndarray:
    """Simulated times of the frames: every ``speed / fps`` seconds from ``start`` to ``stop``.

    >>> frame_times(4.0, 5.0, speed=2.0, fps=10).tolist()
    [4.0, 4.2, 4.4, 4.6, 4.8, 5.0]
    """
    n = int(math.floor((stop - start) * fps / speed + 1e-9)) + 1
    return np.round(start + np.arange(n) * speed / fps, 9)


class Panel:
    """One matplotlib figure redrawn per frame: the env's drawing of the arms, and the errors."""

    def __init__(self, env, start: float, stop: float, size: int, title: str):
        # matplotlib (and PIL in encode_gif) load when a movie is drawn: tenths of a second --help need not pay
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        dpi = 100
        self.fig = Figure(figsize=(2 * size / dpi, size / dpi), dpi=dpi)  # off pyplot: no window, no global state
        FigureCanvasAgg(self.fig)
        self.ax_arms = self.fig.add_axes((0.0, 0.0, 0.5, 1.0))
        self.ax_arms.set_axis_off()
        self.image = None
        self.status = self.ax_arms.text(0.03, 0.97, "", transform=self.ax_arms.transAxes, va="top", fontsize=7)
        caption = f"{env.scenario.n_robots} arms overlaid, one colour each; grey: the target pose $y_d$"
        self.ax_arms.text(0.03, 0.03, caption, transform=self.ax_arms.transAxes, fontsize=6, color="0.4")
        ax = self.fig.add_axes((0.6, 0.17, 0.37, 0.68))
        sc = env.scenario
        if sc.t_on > start:
            ax.axvspan(start, sc.t_on, color="0.9", lw=0, label="controller off")
        self.windows = [(p.start, p.stop) for p in sc.perturbations if isinstance(p, Perturbation)]
        for a, b in self.windows:  # the fixed windows (random ones are drawn per episode)
            if a < stop and b > start:
                ax.axvspan(max(a, start), min(b, stop), color="#f6d5d5", lw=0, label="perturbation")
        (self.track,) = ax.semilogy([], [], color="k", lw=1, label="tracking")
        (self.sync,) = ax.semilogy([], [], color="tab:purple", lw=1, label="synchronization")
        ax.set_xlim(start, stop)
        ax.set_ylim(ERROR_FLOOR, 3.0)
        ax.set_xlabel("t [s]", fontsize=7)
        ax.set_ylabel("error, RMS over robots [rad]", fontsize=7)
        ax.tick_params(labelsize=6)
        ax.set_title(title, fontsize=8)
        ax.legend(loc="upper right", fontsize=5.5, frameon=False, ncol=2)

    def draw(self, arms: np.ndarray, t: float, on: bool, history: tuple) -> np.ndarray:
        """The frame ``(size, 2 size, 3)`` uint8 for the arms image ``arms`` at time ``t``. The axes,
        ticks and labels are drawn once; each frame redraws only the image, the text and the lines."""
        if self.image is None:
            self.image = self.ax_arms.imshow(arms, interpolation="antialiased", animated=True)
            for artist in (self.status, self.track, self.sync):
                artist.set_animated(True)
            self.fig.canvas.draw()
            self.background = self.fig.canvas.copy_from_bbox(self.fig.bbox)
        self.fig.canvas.restore_region(self.background)
        self.image.set_data(arms)
        pert = any(a <= t < b for a, b in self.windows)
        self.status.set_text(f"t = {t:5.2f} s   controller {'on' if on else 'off'}{'   perturbed' if pert else ''}")
        ts, track, sync = history
        self.track.set_data(ts, np.maximum(track, ERROR_FLOOR))
        self.sync.set_data(ts, np.maximum(sync, ERROR_FLOOR))
        for artist in (self.image, self.status, self.track, self.sync):
            artist.axes.draw_artist(artist)
        return np.asarray(self.fig.canvas.buffer_rgba())[..., :3].copy()


def _note(history: tuple[list, list, list], infos: dict) -> None:
    ts, track, sync = history
    ts.append(next(iter(infos.values()))["t"])
    track.append(math.sqrt(np.mean([i["tracking_error"] ** 2 for i in infos.values()])))
    sync.append(math.sqrt(np.mean([i["sync_error"] ** 2 for i in infos.values()])))


def record(env, policy, seed: int, times: np.ndarray, panel: Panel, progress=None) -> list[np.ndarray]:
    """Run one episode and return the frames at ``times`` (until the last or the episode's end)."""
    obs, infos = env.reset(seed=seed)
    policy.reset(seed=seed)
    every = max(1, round(0.01 / env.scenario.control_dt))  # the error curve at 10 ms
    history, frames, k, step = ([], [], []), [], 0, 0
    while True:
        now = next(iter(infos.values()))
        if step % every == 0:
            _note(history, infos)
        while k < len(times) and now["t"] >= times[k] - 1e-9:
            frames.append(panel.draw(env.render(), now["t"], env.task.sim.controller_on, history))
            k += 1
        if k == len(times) or not env.agents:
            return frames
        obs, _, _, _, infos = env.step(policy.act(obs))
        step += 1
        if progress is not None:
            progress(1)


def encode_gif(frames: list[np.ndarray], fps: float) -> bytes:
    """The frames as a looping GIF, on one 128-colour palette taken from the last frame (it holds
    every line drawn), without dithering."""
    from PIL import Image

    palette = Image.fromarray(frames[-1]).quantize(colors=128, dither=Image.Dither.NONE)
    images = [Image.fromarray(f).quantize(palette=palette, dither=Image.Dither.NONE) for f in frames]
    buf = io.BytesIO()
    images[0].save(buf, format="GIF", save_all=True, append_images=images[1:], duration=round(1000 / fps), loop=0)
    return buf.getvalue()


def encode_mp4(frames: list[np.ndarray], fps: float, out: Path) -> None:
    """The frames as an H.264 MP4 at ``out`` (through ffmpeg; written beside it, then renamed)."""
    h, w, _ = frames[0].shape
    tmp = out.with_name(out.name + ".tmp.mp4")
    cmd = ["ffmpeg", "-loglevel", "error", "-y", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{w}x{h}",
           "-r", f"{fps:g}", "-i", "-", "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2", "-pix_fmt", "yuv420p", str(tmp)]  # fmt: skip
    try:
        subprocess.run(cmd, input=b"".join(f.tobytes() for f in frames), check=True, capture_output=True)
        tmp.replace(out)
    except subprocess.CalledProcessError as exc:
        raise OSError(f"ffmpeg failed writing {out}: {exc.stderr.decode(errors='replace').strip()}") from None
    finally:
        tmp.unlink(missing_ok=True)


def render_movie(scenario: str, policy: str, out: Path, seed: int = 0, start: float = 0.0, stop: float | None = None,
                 speed: float = 1.0, fps: float = 20.0, size: int = 300, overrides: dict | None = None,
                 progress: bool = True) -> int:  # fmt: skip
    """Write the movie of one episode to ``out`` and return its number of frames."""
    fmt = check_output(out)
    for name, v, low in (("--speed", speed, 0.0), ("--fps", fps, 0.0)):
        if not (math.isfinite(v) and v > low):
            raise ValueError(f"{name} must be a finite number > 0, got {v}")
    if not 100 <= size <= 2000:
        raise ValueError(f"--size must be between 100 and 2000 pixels, got {size}")
    factory = load_policy(policy)
    env = robosync_v0.parallel_env(scenario, render_mode="rgb_array", **(overrides or {}))
    duration = env.scenario.duration
    stop = duration if stop is None else stop
    if not 0 <= start < stop <= duration:
        raise ValueError(
            f"--start and --stop must satisfy 0 <= start < stop <= {duration:g} s, got {start:g}, {stop:g}"
        )
    times = frame_times(start, stop, speed, fps)
    if len(times) > MAX_FRAMES:
        raise ValueError(
            f"{len(times)} frames is more than {MAX_FRAMES}; raise --speed, lower --fps or shorten the window"
        )
    title = f"{env.scenario.name} \u00b7 {policy} \u00b7 seed {seed}"
    panel = Panel(env, start, stop, size, title)
    n_steps = int(round(stop / env.scenario.control_dt))
    context = f"on {env.scenario.name} seed {seed}"
    try:
        with blamed(policy, context):
            agent = Blamed(factory(env_for(factory, env)), policy, context)
        with tqdm(total=n_steps, desc=f"render {out.name}", unit="step", disable=None if progress else True) as bar:
            frames = record(env, agent, seed, times, panel, progress=bar.update)
    finally:
        env.close()
    if fmt == ".gif":
        write_atomic(out, encode_gif(frames, fps))
    else:
        encode_mp4(frames, fps, out)
    return len(frames)


def run(args: argparse.Namespace) -> int:
    overrides = {k: v for k, v in (("n_robots", args.n_robots), ("duration", args.duration)) if v is not None}
    out = Path(args.out)
    n = render_movie(args.scenario, args.policy, out, seed=args.seed, start=args.start, stop=args.stop,
                     speed=args.speed, fps=args.fps, size=args.size, overrides=overrides)  # fmt: skip
    print(f"wrote {out} ({n} frames at {args.fps:g} fps, {out.stat().st_size / 1e6:.2f} MB)")
    return 0
