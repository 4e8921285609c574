"""The squat as a picture that moves: a run's two chains, straps and torques, frame by frame.

One :class:`Scene` (what every frame shows, sampled at the frame rate) is built from a run's
series (``exo simulate``'s ``run.h5``, ``exo evaluate``'s ``results.h5``: ``t``, ``theta_h``,
``theta_r``, ``F_int``, ``T_H``, ``T_R``) and shown two ways:

* :func:`write_animation`: a ``.gif`` (matplotlib's PillowWriter) or an ``.mp4`` (ffmpeg),
  each frame drawn by :class:`Drawing`;
* :func:`exo.report.player.player_html`: a block of the report, a canvas drawn by inline
  JavaScript from the scene embedded as JSON (no external file: the page works offline),
  with play/pause, a range slider and a time cursor over the report's time plots.

What a frame shows (docs/animation.md):

* the human chain and the exoskeleton chain, each from its *own* angles (SPEC §1: φ_i =
  θ_1 + … + θ_i, the foot fixed, the ankle at the origin) and link lengths (the human's
  Winter × height, the robot's ``robot.lengths`` or the human's), so the two separate
  where the straps stretch (θ_h − θ_R, printed per joint);
* each strap's force on the person, −F_int,j = −T_int,j / r_j (the exoskeleton feels the
  opposite), an arrow at the cuff on the human's link j (:data:`CUFF_FRACTION` of the link
  from joint j), perpendicular to the link, on the side it turns joint j towards, its
  length on the scale of the arrow in the legend;
* the joint torques as bars: the human's alone (no robot), the human's with the robot,
  the robot's T_R;
* the time.

The library is silent; a user's error (an unknown extension, mp4 without ffmpeg, a window
outside the run) is an :class:`~exo.core.errors.ExoError`.
"""

from __future__ import annotations

import shutil
import subprocess
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from PIL import Image  # Pillow comes with matplotlib

from exo.core.errors import ExoError
from exo.model.chain import JOINTS, WINTER_LENGTH
from exo.motion.files import link_points

FORMATS = (".gif", ".mp4")
"""The file types ``exo simulate --animate`` writes."""
DEFAULT_FPS = 20.0
"""Frames per second of ``--animate`` (and of the report's players)."""
MAX_FPS = 60.0
CUFF_FRACTION = 0.6
"""Where a strap's arrow starts: this fraction of link j from joint j (the cuff)."""
ARROW_FRACTION = 0.16
"""The largest strap force of the scene is drawn this fraction of the body height long."""
HUMAN_COLOUR, ROBOT_COLOUR, ALONE_COLOUR, FORCE_COLOUR = "#e0a96d", "#24476b", "#b5b5b5", "#c0392b"
TORQUE_LABELS = ("human alone", "human with robot", "robot T_R")
TORQUE_COLOURS = (ALONE_COLOUR, HUMAN_COLOUR, ROBOT_COLOUR)


def check_target(path: Path) -> str:
    """An animation file the user named, checked before any work: its extension (one of
    :data:`FORMATS`), ffmpeg on PATH for ``.mp4``, an existing folder.  Returns the
    extension."""
    ext = path.suffix.lower()
    if ext not in FORMATS:
        raise ExoError(f"animate: {path}: unknown extension {ext or '(none)'!r}; allowed: "
                       + ", ".join(FORMATS), argument="animate")
    if ext == ".mp4" and shutil.which("ffmpeg") is None:
        raise ExoError(f"animate: {path}: an .mp4 needs ffmpeg on PATH; install ffmpeg "
                       "(e.g. apt-get install ffmpeg) or write a .gif", argument="animate")
    if path.is_dir():
        raise ExoError(f"animate: {path} is a folder, not a file", argument="animate")
    if not path.parent.is_dir():
        raise ExoError(f"animate: {path}: folder {path.parent} does not exist", argument="animate")
    return ext


def check_fps(fps: float) -> float:
    if not 0 < fps <= MAX_FPS:
        raise ExoError(f"animate_fps: must be in (0, {MAX_FPS:g}] frames per second (got {fps:g})",
                       argument="animate_fps")
    return float(fps)


def parse_window(text: str | None) -> tuple[float | None, float | None]:
    """``"T0:T1"`` (s; either side may be left out: ``":4"``, ``"2:"``) as (start, end)."""
    if text is None:
        return None, None
    parts = text.split(":")
    try:
        if len(parts) != 2:
            raise ValueError
        lo, hi = (float(p) if p.strip() else None for p in parts)
    except ValueError:
        raise ExoError(f"animate_window: must be T0:T1 in seconds, e.g. 0:4 or 2: (got {text!r})",
                       argument="animate_window") from None
    if lo is not None and lo < 0:
        raise ExoError(f"animate_window: starts before 0 s (got {text!r})", argument="animate_window")
    if lo is not None and hi is not None and hi <= lo:
        raise ExoError(f"animate_window: must end after it starts (got {text!r})",
                       argument="animate_window")
    return lo, hi


def chain_lengths(height: float, robot_lengths=None) -> tuple[np.ndarray, np.ndarray]:
    """The human's links (Winter × ``height``, SPEC §2) and the robot's (``robot.lengths``,
    None: the human's, SPEC §3), m."""
    human = np.asarray(WINTER_LENGTH, dtype=float) * height
    return human, (human.copy() if robot_lengths is None else np.asarray(robot_lengths, float))


def chain_xy(theta: np.ndarray, lengths) -> np.ndarray:
    """Ankle, knee, hip and shoulder of the chain at the angles ``theta`` (F, 3, rad):
    (F, 4, 2), m; the forward kinematics of :func:`exo.motion.files.link_points`."""
    x, y = link_points(np.atleast_2d(theta), lengths)
    pts = np.zeros((len(x), 4, 2))
    pts[:, 1:, 0], pts[:, 1:, 1] = x, y
    return pts


def cuffs(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each strap's cuff on a chain (``points``: (F, 4, 2)) and the unit direction a positive
    force pushes it (the link's normal turned counter-clockwise, the way θ_j grows): each
    (F, 3, 2)."""
    a, b = points[:, :3], points[:, 1:]
    u = (b - a) / np.linalg.norm(b - a, axis=2, keepdims=True)
    return a + CUFF_FRACTION * (b - a), np.stack([-u[..., 1], u[..., 0]], axis=2)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _round_value(x: float) -> float:
    """1, 2 or 5 × 10^k, the largest not above ``x`` (a legend's reference size)."""
    if x <= 0:
        return 1.0
    e = 10 ** np.floor(np.log10(x))
    return float(max(m for m in (1, 2, 5, 10) if m * e <= x) * e)


@dataclass(frozen=True)
class Scene:
    """Every frame's content, sampled at ``fps`` from a run (SI units)."""

    t: np.ndarray
    """(F,) the frames' times, s (the run's clock)."""
    human: np.ndarray
    """(F, 4, 2) ankle, knee, hip, shoulder of the human, m."""
    robot: np.ndarray | None
    """(F, 4, 2) the exoskeleton's, m; None for the human alone."""
    force: np.ndarray | None
    """(F, 3) the straps' force on the person, −F_int, N (positive: turns θ_j up)."""
    stretch: np.ndarray | None
    """(F, 3) θ_h − θ_R, rad."""
    torques: dict[str, np.ndarray]
    """:data:`TORQUE_LABELS` present → (F, 3) joint torques, N·m."""
    height: float
    """The body's height, m (sets the picture's scale)."""
    fps: float
    title: str = ""
    limits: tuple[float, float, float, float] = field(default=(0, 0, 0, 0))
    """x0, x1, y0, y1 of the chain panel, m: every frame's points and arrows fit."""

    @property
    def frames(self) -> int:
        return len(self.t)

    @property
    def arrow_scale(self) -> float:
        """Arrow length per newton, m/N."""
        top = 0.0 if self.force is None else float(np.max(np.abs(self.force), initial=0.0))
        return ARROW_FRACTION * self.height / top if top > 0 else 0.0

    @property
    def arrow_reference(self) -> float:
        """The legend arrow's force, N."""
        top = 0.0 if self.force is None else float(np.max(np.abs(self.force), initial=0.0))
        return _round_value(top / 2)

    @property
    def torque_ticks(self) -> list[float]:
        """The bars' axis ticks, N·m: multiples of a round step, two or more each side."""
        step = _round_value(self.torque_limit / 1.1 / 2)
        n = int(self.torque_limit // step)
        return [float(k * step) for k in range(-n, n + 1)]

    @property
    def torque_limit(self) -> float:
        """The bars' scale, N·m: the largest torque of the scene, × 1.1."""
        top = max((float(np.max(np.abs(v), initial=0.0)) for v in self.torques.values()), default=0.0)
        return 1.1 * top if top > 0 else 1.0


def frame_rows(t: np.ndarray, fps: float, window: tuple[float | None, float | None] = (None, None)
               ) -> tuple[np.ndarray, np.ndarray]:
    """The frame times ``t0 + k / fps`` within the window and the run's span, and the row of
    ``t`` nearest to each."""
    t = np.asarray(t, dtype=float)
    lo, hi = window
    start = t[0] if lo is None else lo
    end = t[-1] if hi is None else min(hi, t[-1])
    if start > t[-1]:
        raise ExoError(f"animate_window: starts at {start:g} s, after the run's end "
                       f"({t[-1]:.3g} s)", argument="animate_window")
    start = max(start, t[0])
    times = start + np.arange(int(np.floor((end - start) * fps + 1e-9)) + 1) / fps
    i = np.clip(np.searchsorted(t, times), 1, len(t) - 1)
    rows = np.where(np.abs(t[i - 1] - times) <= np.abs(t[i] - times), i - 1, i)
    return times, rows


def scene(run: dict, alone: dict | None, human_lengths, robot_lengths, height: float, *,
          fps: float = DEFAULT_FPS, window: tuple[float | None, float | None] = (None, None),
          title: str = "") -> Scene:
    """The scene of a run's series (``run``: with the robot, or the human alone; ``alone``:
    the human alone on the same reference, for its torque), at ``fps`` over ``window``."""
    times, rows = frame_rows(run["t"], fps, window)
    human = chain_xy(np.asarray(run["theta_h"])[rows], human_lengths)
    has_robot = "theta_r" in run
    robot = chain_xy(np.asarray(run["theta_r"])[rows], robot_lengths) if has_robot else None
    force = -np.asarray(run["F_int"], float)[rows] if has_robot else None  # on the human
    stretch = (np.asarray(run["theta_h"]) - np.asarray(run["theta_r"]))[rows] if has_robot else None
    torques: dict[str, np.ndarray] = {}
    if alone is not None and "T_H" in alone:
        _, arows = frame_rows(alone["t"], fps, (times[0], times[-1]))
        n = min(len(arows), len(times))  # a diverged run's alone is longer: same times
        torques[TORQUE_LABELS[0]] = np.pad(np.asarray(alone["T_H"], float)[arows[:n]],
                                           ((0, len(times) - n), (0, 0)), mode="edge")
    if has_robot:
        torques[TORQUE_LABELS[1]] = np.asarray(run["T_H"], float)[rows]
        torques[TORQUE_LABELS[2]] = np.asarray(run["T_R"], float)[rows]
    elif not torques:
        torques[TORQUE_LABELS[0]] = np.asarray(run["T_H"], float)[rows]
    s = Scene(times, human, robot, force, stretch, torques, float(height), float(fps), title)
    return replace(s, limits=_limits(s))


def _limits(s: Scene) -> tuple[float, float, float, float]:
    pts = [s.human.reshape(-1, 2)]
    if s.robot is not None:
        pts.append(s.robot.reshape(-1, 2))
        base, n = cuffs(s.human)
        pts.append((base + n * (s.force * s.arrow_scale)[..., None]).reshape(-1, 2))
    head = s.human[:, 3] + 0.1 * s.height * _unit(s.human[:, 3] - s.human[:, 2])
    pts += [head + 0.06 * s.height, head - 0.06 * s.height]
    p = np.concatenate(pts)
    H = s.height
    x0, x1 = min(p[:, 0].min(), -0.08 * H) - 0.08 * H, max(p[:, 0].max(), 0.16 * H) + 0.08 * H
    y1 = max(p[:, 1].max() + 0.04 * H, 0.6 * H)
    return float(x0), float(x1), float(-0.08 * H), float(y1)


# ---------------------------------------------------------------------------- files

class Drawing:
    """A matplotlib figure of one scene; :meth:`draw` sets it to a frame.  The artists
    (``human_line``, ``robot_line``, ...) hold the frame's data, which the tests read."""

    def __init__(self, s: Scene, dpi: float = 90):
        import matplotlib  # heavy: imported only when a figure is drawn

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        self.s, self.plt = s, plt
        H = s.height
        x0, x1, y0, y1 = s.limits
        self.fig = fig = plt.figure(figsize=(9.6, 4.8), dpi=dpi)
        box = (0.01, 0.08, 0.5, 0.8)
        ax = fig.add_axes(box)
        # metres are metres both ways: widen whichever range is short of the box's aspect
        aspect = box[2] * 9.6 / (box[3] * 4.8)
        if (x1 - x0) < aspect * (y1 - y0):
            c, half = (x0 + x1) / 2, aspect * (y1 - y0) / 2
            x0, x1 = c - half, c + half
        else:
            y1 = y0 + (x1 - x0) / aspect
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.axis("off")
        ax.axhline(0, color="#555", lw=1.5, zorder=1)
        ax.axhspan(y0 - H, 0, color="#e6e6e6", zorder=0)  # the floor
        ax.plot([-0.04 * H, 0.14 * H], [0.005 * H, 0.005 * H], color="#555", lw=5,
                solid_capstyle="round", zorder=2)  # the foot, fixed
        self.human_line, = ax.plot([], [], "-o", color=HUMAN_COLOUR, lw=9, ms=9, alpha=0.85,
                                   solid_capstyle="round", zorder=3, label="human")
        from matplotlib.patches import Circle

        self.head = Circle((0, 0), 0.055 * H, color=HUMAN_COLOUR, alpha=0.85, zorder=3)
        ax.add_patch(self.head)
        self.robot_line = self.quiver = None
        handles = [self.human_line]
        if s.robot is not None:
            self.robot_line, = ax.plot([], [], "-s", color=ROBOT_COLOUR, lw=2.5, ms=5, zorder=4,
                                       label="exoskeleton")
            handles.append(self.robot_line)
            base, _ = cuffs(s.human[:1])
            self.quiver = ax.quiver(base[0, :, 0], base[0, :, 1], np.zeros(3), np.zeros(3),
                                    color=FORCE_COLOUR, angles="xy", scale_units="xy",
                                    scale=1.0, width=0.012, zorder=5)
            ref = s.arrow_reference
            ax.quiverkey(self.quiver, 0.72, 0.03, ref * s.arrow_scale, f"strap force {ref:g} N",
                         labelpos="E", coordinates="axes", fontproperties={"size": 8})
        from matplotlib.lines import Line2D

        ax.legend(handles=[Line2D([], [], color=h.get_color(), lw=min(h.get_linewidth(), 6),
                                  alpha=h.get_alpha(), label=h.get_label()) for h in handles],
                  loc="upper left", fontsize=8, frameon=False)
        self.time_text = fig.text(0.02, 0.93, "", fontsize=11, weight="bold")
        self.stretch_text = fig.text(0.02, 0.03, "", fontsize=8, family="monospace")
        if s.title:
            fig.text(0.98, 0.95, s.title, fontsize=8, ha="right")
        bx = fig.add_axes((0.62, 0.14, 0.36, 0.72))
        lim = s.torque_limit
        bx.set_ylim(-lim, lim)
        bx.axhline(0, color="k", lw=0.8)
        bx.set_xticks(range(3), JOINTS)
        bx.set_ylabel("joint torque (N·m)")
        bx.set_title("joint torques", fontsize=10)
        n = len(s.torques)
        w = 0.8 / n
        self.bars = {}
        for i, label in enumerate(s.torques):
            c = TORQUE_COLOURS[TORQUE_LABELS.index(label)]
            self.bars[label] = bx.bar(np.arange(3) + (i - (n - 1) / 2) * w, np.zeros(3), w * 0.95,
                                      color=c, label=label, edgecolor="#333", linewidth=0.5)
        bx.legend(fontsize=8, loc="upper right", ncol=1, frameon=False)
        for sp in ("top", "right"):
            bx.spines[sp].set_visible(False)

    def draw(self, k: int) -> None:
        s, H = self.s, self.s.height
        p = s.human[k]
        self.human_line.set_data(p[:, 0], p[:, 1])
        self.head.center = tuple(p[3] + 0.1 * H * _unit(p[3] - p[2]))
        if s.robot is not None:
            r = s.robot[k]
            self.robot_line.set_data(r[:, 0], r[:, 1])
            base, n = cuffs(s.human[k:k + 1])
            v = n[0] * (s.force[k] * s.arrow_scale)[:, None]
            self.quiver.set_offsets(base[0])
            self.quiver.set_UVC(v[:, 0], v[:, 1])
            d = np.degrees(s.stretch[k])
            self.stretch_text.set_text("θh − θR  " + "  ".join(
                f"{j} {x:+.2f}°" for j, x in zip(JOINTS, d, strict=True)))
        for label, bars in self.bars.items():
            for b, h in zip(bars, s.torques[label][k], strict=True):
                b.set_height(h)
        self.time_text.set_text(f"t = {s.t[k]:5.2f} s")

    def moving(self) -> list:
        """The artists :meth:`draw` changes."""
        out = [self.human_line, self.head, self.time_text, self.stretch_text]
        out += [b for bars in self.bars.values() for b in bars]
        return out + [a for a in (self.robot_line, self.quiver) if a is not None]

    @property
    def size(self) -> tuple[int, int]:
        w, h = self.fig.canvas.get_width_height()
        return int(w), int(h)

    def frames(self):
        """Every frame as raw RGBA bytes: the still parts drawn once, then per frame only
        :meth:`moving`, over that background."""
        moving = self.moving()
        for a in moving:
            a.set_animated(True)
        canvas = self.fig.canvas
        canvas.draw()
        background = canvas.copy_from_bbox(self.fig.bbox)
        for k in range(self.s.frames):
            self.draw(k)
            canvas.restore_region(background)
            for a in moving:
                self.fig.draw_artist(a)
            yield bytes(canvas.buffer_rgba())

    def close(self) -> None:
        self.plt.close(self.fig)


def write_animation(s: Scene, path: Path) -> int:
    """Write the scene to ``path`` (``.gif`` or ``.mp4``, :func:`check_target`), through a
    temporary name renamed into place; returns the number of frames.

    Each frame redraws only what moves over a background drawn once (matplotlib's
    blitting), and the frames go to Pillow (one shared palette) or to ffmpeg's stdin as raw
    RGBA: ``savefig`` per frame would take 0.1 s a frame."""
    ext = check_target(path)
    tmp = path.with_name(f".{path.stem}.partial{ext}")
    d = Drawing(s)
    try:
        frames = d.frames()
        (_gif if ext == ".gif" else _mp4)(frames, tmp, s.fps, d.size)
        tmp.replace(path)
    finally:
        d.close()
        tmp.unlink(missing_ok=True)
    return s.frames


def _gif(frames, path: Path, fps: float, size: tuple[int, int]) -> None:
    images = [Image.frombuffer("RGBA", size, f, "raw", "RGBA", 0, 1).convert("RGB") for f in frames]
    # one palette for every frame, from a strip of a few (the colours never change)
    pick = images[:: max(1, len(images) // 6)]
    strip = Image.new("RGB", (size[0], size[1] * len(pick)))
    for i, im in enumerate(pick):
        strip.paste(im, (0, size[1] * i))
    palette = strip.quantize(colors=128, method=Image.Quantize.MEDIANCUT)
    out = [im.quantize(palette=palette, dither=Image.Dither.NONE) for im in images]
    out[0].save(path, save_all=True, append_images=out[1:], duration=round(1000 / fps),
                loop=0, optimize=False)


def _mp4(frames, path: Path, fps: float, size: tuple[int, int]) -> None:
    w, h = size
    cmd = [shutil.which("ffmpeg") or "ffmpeg", "-loglevel", "error", "-y", "-f", "rawvideo",
           "-pix_fmt", "rgba", "-s", f"{w}x{h}", "-r", f"{fps:g}", "-i", "-",
           "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2", "-vcodec", "libx264", "-pix_fmt", "yuv420p",
           str(path)]
    with subprocess.Popen(cmd, stdin=subprocess.PIPE, stderr=subprocess.PIPE) as p:
        try:
            for f in frames:
                p.stdin.write(f)
        except BrokenPipeError:
            pass
        _, err = p.communicate()
    if p.returncode != 0:
        raise ExoError(f"animate: ffmpeg failed on {path.name}: "
                       f"{err.decode(errors='replace').strip().splitlines()[-1:]}",
                       argument="animate")


# ---------------------------------------------------------------------------- the report


