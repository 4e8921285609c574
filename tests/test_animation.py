"""The squat animation (exo/report/animation.py, docs/animation.md): what it draws is the chains'
forward kinematics, the report's player is self-contained, and ``exo simulate --animate``
refuses a file it cannot write before any work."""

from __future__ import annotations

import json
import re
import shutil
from html.parser import HTMLParser

import numpy as np
import pytest
from conftest import SMOKE, run_exo

from exo.report import animation, player
from exo.report.markup import render

H = 1.80
LENGTHS = (0.246 * H, 0.245 * H, 0.288 * H)  # SPEC §2's Winter link lengths, typed again
ROBOT = (0.43, 0.46, 0.50)  # links other than the human's, so the two chains differ


def _fk(theta: np.ndarray, lengths) -> np.ndarray:
    """Ankle, knee, hip, shoulder of SPEC §1's chain, written out joint by joint: the shank
    at θ1 from the horizontal, the thigh at θ1 + θ2, the trunk at θ1 + θ2 + θ3."""
    out = np.zeros((len(theta), 4, 2))
    for n, (a, k, h) in enumerate(theta):
        x = y = 0.0
        for i, phi in enumerate((a, a + k, a + k + h)):
            x += lengths[i] * np.cos(phi)
            y += lengths[i] * np.sin(phi)
            out[n, i + 1] = x, y
    return out


def _squat_series(duration: float = 2.0, step: float = 0.002) -> tuple[dict, dict]:
    """A squat-shaped run (down and up once), with a robot lagging the human by a few
    degrees, and the human alone's torque."""
    t = np.arange(0, duration + step / 2, step)
    s = 0.5 * (1 - np.cos(2 * np.pi * t / duration))  # 0 → 1 → 0
    th = np.stack([np.pi / 2 - 0.5 * s, 1.9 * s, -2.1 * s], axis=1)
    tr = th - np.radians([1.0, -3.0, 2.0]) * s[:, None]
    T = np.stack([10 * s, -150 * s, 120 * s], axis=1)
    run = {"t": t, "theta_h": th, "theta_r": tr, "F_int": T / 0.4, "T_H": 0.3 * T, "T_R": -T}
    return run, {"t": t, "theta_h": th, "T_H": T}


@pytest.fixture(scope="module")
def squat():
    run, alone = _squat_series()
    return run, alone, animation.scene(run, alone, LENGTHS, ROBOT, H, fps=20, title="test")


def test_frames_are_sampled_at_the_frame_rate_within_the_window():
    run, alone = _squat_series(3.0)
    s = animation.scene(run, alone, LENGTHS, LENGTHS, H, fps=10, window=(0.5, 2.0))
    # 0.5, 0.6, …, 2.0 s: every frame at a control step of the run (2 ms grid)
    np.testing.assert_allclose(s.t, 0.5 + np.arange(16) / 10, atol=1e-12)
    assert animation.scene(run, alone, LENGTHS, LENGTHS, H, fps=25).frames == 76
    with pytest.raises(animation.ExoError, match="after the run's end"):
        animation.scene(run, alone, LENGTHS, LENGTHS, H, fps=10, window=(5.0, None))
    assert animation.parse_window(":4") == (None, 4.0)
    for bad in ("4", "a:b", "3:1", "-1:2"):
        with pytest.raises(animation.ExoError, match=r"^animate_window"):
            animation.parse_window(bad)


def test_the_drawn_joints_are_the_forward_kinematics(squat):
    """At sampled frames the figure's human and exoskeleton lines pass through the joints of
    each chain's own angles and links (the exoskeleton's differ: its own links, lagging
    angles), and the report's JSON holds the same points (rounded to 0.1 mm)."""
    run, _, s = squat
    d = animation.Drawing(s)
    data = player.scene_data(s)
    try:
        for k in (0, s.frames // 3, s.frames // 2, s.frames - 1):
            row = int(np.argmin(np.abs(run["t"] - s.t[k])))
            human = _fk(run["theta_h"][row:row + 1], LENGTHS)[0]
            robot = _fk(run["theta_r"][row:row + 1], ROBOT)[0]
            d.draw(k)
            np.testing.assert_allclose(np.column_stack(d.human_line.get_data()), human, atol=1e-12)
            np.testing.assert_allclose(np.column_stack(d.robot_line.get_data()), robot, atol=1e-12)
            np.testing.assert_allclose(data["human"][k], human[1:], atol=0.51e-4)
            np.testing.assert_allclose(data["robot"][k], robot[1:], atol=0.51e-4)
            # each strap's arrow: on the person's link, −F_int long at the legend's scale
            base = human[:3] + animation.CUFF_FRACTION * (human[1:] - human[:3])
            np.testing.assert_allclose(d.quiver.get_offsets(), base, atol=1e-12)
            np.testing.assert_allclose(np.hypot(d.quiver.U, d.quiver.V),
                                       np.abs(run["F_int"][row]) * s.arrow_scale, rtol=1e-9)
        assert not np.allclose(human, robot)  # two chains, not one drawn twice
    finally:
        d.close()


def test_a_gif_is_written_frame_by_frame(squat, tmp_path):
    from PIL import Image

    _, _, s = squat
    out = tmp_path / "squat.gif"
    assert animation.write_animation(s, out) == s.frames
    with Image.open(out) as im:
        assert im.n_frames == s.frames and im.info["duration"] == 50
        frames = []
        for k in (0, s.frames // 2):
            im.seek(k)
            frames.append(np.asarray(im.convert("RGB"), float))
    assert np.abs(frames[0] - frames[1]).mean() > 0.5  # the squat moves
    assert [p.name for p in tmp_path.iterdir()] == ["squat.gif"]  # no partial file left


@pytest.mark.skipif(shutil.which("ffmpeg") is None, reason="no ffmpeg on PATH")
def test_an_mp4_is_written_through_ffmpeg(squat, tmp_path):
    import subprocess

    _, _, s = squat
    out = tmp_path / "squat.mp4"
    assert animation.write_animation(s, out) == s.frames
    probe = subprocess.run(["ffprobe", "-v", "error", "-count_frames", "-show_entries",
                            "stream=nb_read_frames,codec_name", "-of", "csv=p=0", str(out)],
                           capture_output=True, text=True, check=True).stdout
    assert probe.split(",")[0] == "h264" and int(probe.split(",")[1]) == s.frames


class _Links(HTMLParser):
    """Every src/href attribute and every inline script's text."""

    def __init__(self):
        super().__init__()
        self.refs, self.scripts, self._in_script = [], [], False

    def handle_starttag(self, tag, attrs):
        self.refs += [v for k, v in attrs if k in ("src", "href") and v]
        self._in_script = tag == "script"

    def handle_endtag(self, tag):
        self._in_script = False

    def handle_data(self, data):
        if self._in_script:
            self.scripts.append(data)


def _external(text: str) -> list[str]:
    return re.findall(r"https?://|//cdn", text)


def test_the_report_page_plays_offline(squat, tmp_path):
    """The player block and a figure with a time cursor, rendered by exo.report.markup as the
    report renders them: no external address in any src, href or script."""
    _, _, s = squat
    from PIL import Image

    Image.new("RGB", (30, 10), "white").save(tmp_path / "fig.png")
    cursor = ("unseen", player.cursor_overlay([(0.1, 0.2, 0.3, 0.9, 0.0, 2.0)]))
    _, page = render([("h2", "squat"), ("html", player.player_html(s, "unseen"), "(html)"),
                      ("img", "fig.png", "a time plot", cursor)], "t", tmp_path)
    p = _Links()
    p.feed(page)
    assert p.refs and all(r.startswith("data:") for r in p.refs)
    assert len(p.scripts) == 2 and not _external(" ".join(p.scripts))
    assert "class='exo-cursor' data-group='unseen'" in page
    for part in ("<canvas class='exo-squat'", "type='range'", "class='exo-play'"):
        assert part in page
    data = json.loads(next(x for x in p.scripts if x.startswith("{")))
    assert len(data["t"]) == s.frames and set(data["torques"]) == set(animation.TORQUE_LABELS)


def _one_error(p) -> str:
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert p.returncode == 2 and len(lines) == 1 and lines[0].startswith("error:"), p.stderr
    return lines[0]


def test_an_unknown_extension_is_refused_before_any_work(root, tmp_path):
    out = tmp_path / "x.bmp"
    line = _one_error(run_exo("simulate", "--config", SMOKE, "--controller", "none",
                              "--animate", out, root=root))
    assert "--animate" in line and ".gif, .mp4" in line
    assert not out.exists() and [p.name for p in root.iterdir()] == ["kernels"]


def test_mp4_without_ffmpeg_is_refused_before_any_work(root, tmp_path, monkeypatch, capfd):
    """ffmpeg taken off PATH (shutil.which): the real command, in this process."""
    import shutil

    import typer

    from exo_cli.commands import simulate

    monkeypatch.setenv("EXO_ARTIFACTS", str(root))
    monkeypatch.setattr(shutil, "which", lambda name, *a, **k: None)
    out = tmp_path / "x.mp4"
    with pytest.raises(typer.Exit) as exit_:
        simulate(config=SMOKE, controller="none", animate=out, set_=[])
    err = capfd.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert exit_.value.exit_code == 2 and len(lines) == 1 and lines[0].startswith("error:"), err
    assert "ffmpeg" in lines[0] and ".gif" in lines[0]
    assert not out.exists() and [p.name for p in root.iterdir()] == ["kernels"]


def test_simulate_animates_the_run(root, tmp_path):
    """The real CLI, the human alone (no kernels to build): a GIF of the run's window at the
    asked frame rate; the report-size window arithmetic of frame_rows."""
    from PIL import Image

    out = tmp_path / "alone.gif"
    p = run_exo("simulate", "--config", SMOKE, "--controller", "none", "--animate", out,
                "--animate-fps", "10", "--animate-window", "0.5:1.2", root=root)
    assert p.returncode == 0, p.stderr
    assert f"animation: {out} (8 frames at 10 fps" in " ".join(p.stdout.split())
    with Image.open(out) as im:
        assert im.n_frames == 8 and im.info["duration"] == 100


def test_the_report_embeds_a_player_per_squat_and_nothing_external(pipeline):
    """The smoke pipeline's report.html: no external address in any src, href or script; a
    player for the unseen case and each recorded squat, its points the forward kinematics of
    evaluate's series at the frame times; a time cursor over figs. 5–8."""
    from exo.sim.h5io import read_group

    page = (pipeline["report"] / "report.html").read_text()
    p = _Links()
    p.feed(page)
    assert p.refs and all(r.startswith("data:") for r in p.refs)
    assert not _external(" ".join(p.scripts))
    metrics = json.loads((pipeline["evaluate"] / "metrics.json").read_text())
    players = [json.loads(x) for x in p.scripts if x.startswith("{")]
    assert len(players) == 1 + len(metrics.get("recorded", []))
    assert page.count("class='exo-cursor' data-group='unseen'") == 4
    run = read_group(pipeline["evaluate"] / "results.h5", "unseen/hybrid")
    d = next(x for x in players if x["group"] == "unseen")
    height = metrics["case"]["height"]
    assert d["fps"] == player.REPORT_FPS and d["t"][-1] <= run["t"][-1] + 1e-9
    for k in (0, len(d["t"]) // 2, len(d["t"]) - 1):
        row = int(np.argmin(np.abs(run["t"] - d["t"][k])))
        L = tuple(f * height for f in (0.246, 0.245, 0.288))
        np.testing.assert_allclose(d["human"][k], _fk(run["theta_h"][row:row + 1], L)[0, 1:],
                                   atol=0.51e-4)
        np.testing.assert_allclose(d["robot"][k], _fk(run["theta_r"][row:row + 1], L)[0, 1:],
                                   atol=0.51e-4)
