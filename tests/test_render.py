"""Rendering as a user meets it: ``robosync render`` writes a movie of the arms and the errors, and
``render_mode="human"`` without a display says so."""

from __future__ import annotations

import shutil

import matplotlib
import numpy as np
import pytest
from PIL import Image

from baselines.cli import main
from envs import robosync_v0
from envs.robosync import render as env_render


def _frames(path) -> list[np.ndarray]:
    im = Image.open(path)
    out = []
    for k in range(im.n_frames):
        im.seek(k)
        out.append(np.asarray(im.convert("RGB")))
    return out


def test_render_writes_a_gif_of_the_arms_and_the_errors(tmp_path, capsys):
    out = tmp_path / "nominal.gif"
    argv = ["render", "--scenario", "nominal", "--stop", "0.5", "--fps", "10", "--size", "120", "--out", str(out)]
    assert main(argv) == 0
    assert f"wrote {out} (6 frames at 10 fps" in capsys.readouterr().out
    frames = _frames(out)
    assert len(frames) == 6 and frames[0].shape == (120, 240, 3)
    arms = [f[:, :120].astype(int) for f in frames]
    assert all(np.abs(a - b).sum() > 0 for a, b in zip(arms, arms[1:]))  # the arms move
    grey = np.all(np.abs(frames[0][:, :120].astype(int) - env_render.TARGET) <= 8, axis=-1)
    assert grey.sum() > 50  # the target pose is drawn
    errors = [f[:, 130:].astype(int) for f in frames]
    assert np.abs(errors[-1] - errors[0]).sum() > 0  # the error curves grow
    assert list(tmp_path.iterdir()) == [out]  # no temporary file left


def test_render_window_and_speed_set_the_frame_count(tmp_path, capsys):
    out = tmp_path / "paper.gif"
    argv = ["render", "--start", "4.8", "--stop", "5.4", "--speed", "2", "--fps", "10", "--size", "100",
            "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    assert len(_frames(out)) == 4  # 4.8, 5.0, 5.2, 5.4 s


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--out", "{tmp}/arms.avi"], "unknown movie format '.avi'; expected a file ending in .gif or .mp4"),
        (["--out", "{tmp}/missing/arms.gif"], "missing does not exist; expected a file in an existing folder"),
        (["--start", "3", "--stop", "2", "--out", "{tmp}/a.gif"], "0 <= start < stop <= 20 s, got 3, 2"),
        (["--stop", "25", "--out", "{tmp}/a.gif"], "0 <= start < stop <= 20 s"),
        (["--fps", "0", "--out", "{tmp}/a.gif"], "--fps must be a finite number > 0"),
        (["--size", "10", "--out", "{tmp}/a.gif"], "--size must be between 100 and 2000"),
        (["--policy", "nope", "--out", "{tmp}/a.gif"], "unknown policy 'nope'"),
        (["--scenario", "papr", "--out", "{tmp}/a.gif"], "unknown scenario preset 'papr'"),
    ],
)
def test_render_mistakes_are_one_line_and_write_nothing(argv, message, tmp_path, capsys):
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    assert main(["render", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("robosync render: error: ") and message in err, err
    assert list(tmp_path.iterdir()) == []


def test_mp4_without_ffmpeg_says_so(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(shutil, "which", lambda name: None)
    assert main(["render", "--out", str(tmp_path / "a.mp4")]) == 2
    assert "needs ffmpeg on the PATH" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.skipif(shutil.which("ffmpeg") is None, reason="ffmpeg is not on the PATH")
def test_mp4_with_ffmpeg(tmp_path):
    out = tmp_path / "a.mp4"
    assert main(["render", "--scenario", "nominal", "--stop", "0.3", "--fps", "10", "--size", "100",
                 "--out", str(out)]) == 0  # fmt: skip
    assert out.read_bytes()[4:8] == b"ftyp" and list(tmp_path.iterdir()) == [out]


# --- human mode ----------------------------------------------------------------------------------


def _run_human() -> tuple[list, object]:
    env = robosync_v0.parallel_env("nominal", render_mode="human", duration=0.1)
    env.reset(seed=0)
    results = []
    with pytest.warns(UserWarning) as caught:
        while env.agents:
            env.step({a: np.zeros(2) for a in env.agents})
        results.append(env.render())
        results.append(env.render())
    env.close()
    return results, caught


def test_human_mode_without_a_display_warns_once(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    matplotlib.use("agg")  # what matplotlib falls back to without a display
    results, caught = _run_human()
    messages = [str(w.message) for w in caught if "no display" in str(w.message)]
    assert results == [None, None] and len(messages) == 1
    assert (
        "render_mode='human' has no display to draw on (matplotlib's backend is 'agg', DISPLAY is not set)"
        in messages[0]
    )
    assert "render_mode='rgb_array'" in messages[0] and "robosync render" in messages[0]


def test_human_mode_with_a_display_shows_every_frame(monkeypatch):
    shown = []

    class Viewer:
        def show(self, frame, fps):
            shown.append(frame.shape)

        def close(self):
            shown.append("closed")

    monkeypatch.setattr(env_render, "no_display_reason", lambda: None)
    monkeypatch.setattr(env_render, "HumanViewer", Viewer)
    env = robosync_v0.parallel_env("nominal", render_mode="human", duration=0.1)
    env.reset(seed=0)
    while env.agents:
        env.step({a: np.zeros(2) for a in env.agents})
    assert env.render() is None
    env.close()
    assert shown[-1] == "closed" and len(shown) >= 5 and shown[0] == (400, 400, 3)


@pytest.mark.parametrize(
    ("out", "message"),
    [
        ("/proc/arms.gif", "--out /proc/arms.gif: cannot write there"),
        (
            "/etc/passwd/arms.gif",
            "--out /etc/passwd/arms.gif: /etc/passwd is a file; expected a file in an existing folder",
        ),
    ],
)
def test_render_checks_the_out_path_before_the_run(out, message, capsys):
    assert main(["render", "--out", out]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1, err


@pytest.mark.parametrize(("t_on", "first", "last"), [(0.0, True, True), (0.05, False, True)])
def test_the_status_says_on_from_t_on(t_on, first, last):
    from agents.classical import make_zero
    from baselines.render import record

    class Status:
        def draw(self, arms, t, on, history):
            seen.append(on)

    seen = []
    env = robosync_v0.parallel_env("nominal", render_mode="rgb_array", duration=0.1, t_on=t_on)
    record(env, make_zero(env), 0, np.array([0.0, 0.1]), Status())
    env.close()
    assert seen == [first, last]  # at t = 0 with t_on = 0 the controller is on, not "off"
