"""Recorded motion: a table read from an OpenSim ``.mot``/``.sto`` or CSV file
(:mod:`exo.motion.files`) to exo's three-link reference.

The conversion (docs/motion.md states it with its sign conventions).  OpenSim's coordinates
are rotations about the lateral axis, counter-clockwise seen from the right (x forward, y
up), the same sense as exo's angles.  With the foot flat on the ground (exo's fixed foot)::

    θ1 = 90° − ankle dorsiflexion          (shank from the horizontal)
    θ2 = knee flexion                       (thigh relative to the shank)
    θ3 = 90° + trunk − θ1 − θ2              (trunk = pelvis_tilt + lumbar_extension, absolute)

gait2354/gait2392 give knee flexion negative (``knee_angle_r`` = −flexion), Rajagopal 2015
and its descendants (LaiUhlrich 2022) positive.  A model without the pelvis column takes the
trunk relative to the thigh instead, ``θ3 = lumbar_extension − hip_flexion``; the two agree
when the foot is flat, and the foot's tilt (their difference) is reported.

Processing, in order: validation (monotonic time, rate, NaN gaps, units), a zero-lag
Butterworth low-pass (forward and backward, cutoff corrected so that the pair is −3 dB at
``motion.cutoff_hz``: Winter's correction), a quintic spline through the filtered samples
for θ̇ and θ̈, resampling at the control step, segmentation into squat cycles at the
knee-flexion peaks, and the checks against the joint limits and the body's reach.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
from scipy.interpolate import make_interp_spline
from scipy.signal import butter, find_peaks, sosfiltfilt, sosfreqz

from exo.config.references import (  # noqa: F401  (the names of a recorded squat, re-exported)
    MotionError,
    file_error,
    file_sha256,
    parse_reference,
    reference_label,
)
from exo.config.schema import CoordinateMap, MapEntry, Motion
from exo.motion.files import ANKLE_HEIGHT, MODELS, MotionTable, chain_points, read_table
from exo.motion.trajectories import hermite5

MIN_DROP_M = 0.1
"""Comparing the file's pelvis drop with the chain's needs a squat: below this hip drop of
the chain it is skipped."""

MIN_CYCLE_S = 0.5
"""Two knee-flexion peaks closer than this are one squat."""


# -- reading ----------------------------------------------------------------------------


# -- validation and conversion ----------------------------------------------------------


def _model_of(table: MotionTable, cfg: Motion) -> tuple[str, CoordinateMap]:
    if cfg.model == "custom":
        if cfg.coordinates is None:
            raise MotionError("motion.coordinates: required with motion.model custom")
        return "custom", cfg.coordinates
    if cfg.model != "auto":
        return cfg.model, MODELS[cfg.model]
    side = "l" if cfg.side == "l" else "r"
    knee = table.columns.get(f"knee_angle_{side}")
    if knee is None:
        hint = _side_hint(table, MapEntry(column="knee_angle_{side}"), cfg.side)
        raise file_error(table.path, f"no column 'knee_angle_{side}'{hint or ' to tell the model by'} "
                    f"(columns found: {', '.join(table.columns)})"
                    + ("" if hint else ": name the model (--model, motion.model), or map "
                       "the columns (motion.model custom, motion.coordinates)"))
    finite = knee[np.isfinite(knee)]
    lo, hi = (float(np.min(finite)), float(np.max(finite))) if finite.size else (0.0, 0.0)
    model = "gait2392" if -lo > hi else "rajagopal"
    table.notes.append(f"model: {model} (motion.model auto: knee_angle_{side} is "
                       f"{'negative' if model == 'gait2392' else 'positive'} in flexion)")
    return model, MODELS[model]


def _column(table: MotionTable, entry: MapEntry, side: str) -> tuple[np.ndarray, str]:
    """The entry's values in degrees (sign and offset applied), and the column(s) read."""
    sides = ("r", "l") if side == "mean" else (side,)
    names = [entry.column.format(side=s) for s in sides]
    if len(set(names)) == 1:
        names = names[:1]
    missing = [n for n in names if n not in table.columns]
    if missing:
        raise file_error(table.path, f"no column {missing[0]!r}{_side_hint(table, entry, side)} "
                    f"(columns found: {', '.join(table.columns)})")
    vals = np.mean([table.columns[n] for n in names], axis=0)
    if not table.in_degrees:
        vals = np.degrees(vals)
    return entry.sign * vals + entry.offset_deg, "+".join(names)


def _side_hint(table: MotionTable, entry: MapEntry, side: str) -> str:
    """What to do when a side's column is missing and the other side's is there."""
    if "{side}" not in entry.column:
        return ""
    have = [s for s in ("r", "l") if entry.column.format(side=s) in table.columns]
    if side == "mean" and have:
        return f": motion.side mean needs both legs, the file has only {have[0]} (--side {have[0]})"
    if have and side not in have:
        return f": the file has the other leg, use --side {have[0]} (motion.side)"
    return ""


def _fill_gaps(path: Path, t: np.ndarray, x: np.ndarray, name: str, max_gap: float,
               first_line: int, notes: list[str]) -> np.ndarray:
    bad = ~np.isfinite(x)
    if not bad.any():
        return x
    if bad.all():
        raise file_error(path, f"column {name!r}: no finite value")
    edges = np.flatnonzero(np.diff(np.concatenate([[0], bad.astype(int), [0]])))
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        where = (f"line {first_line + a}" if b - a == 1 else
                 f"lines {first_line + a}–{first_line + b - 1}")
        if a == 0 or b == len(x):
            raise file_error(path, f"column {name!r}, {where}: missing values at the file's start "
                        "or end cannot be interpolated")
        gap = t[b] - t[a - 1]
        if gap > max_gap:
            raise file_error(path, f"column {name!r}, {where}: a gap of {gap:.3f} s (more than "
                        f"motion.max_gap_s = {max_gap} s)")
    out = x.copy()
    out[bad] = np.interp(t[bad], t[~bad], x[~bad])
    notes.append(f"column {name!r}: {int(bad.sum())} missing values interpolated")
    return out


def lowpass(x: np.ndarray, rate: float, cutoff: float, order: int) -> np.ndarray:
    """Zero-lag Butterworth low-pass along axis 0: an ``order`` design run forwards and
    backwards, its cutoff raised so that the pair's gain at ``cutoff`` is 1/√2 (Winter's
    correction for the second pass, with the bilinear transform's prewarping)."""
    c = (math.sqrt(2.0) - 1.0) ** (1.0 / (2 * order))
    wd = math.atan(math.tan(math.pi * cutoff / rate) / c) * 2 / math.pi  # of Nyquist
    sos = butter(order, wd, output="sos")
    return sosfiltfilt(sos, x, axis=0)


def lowpass_gain(f: np.ndarray, rate: float, cutoff: float, order: int) -> np.ndarray:
    """The forward–backward pair's amplitude gain at ``f`` (Hz), by design."""
    c = (math.sqrt(2.0) - 1.0) ** (1.0 / (2 * order))
    wd = math.atan(math.tan(math.pi * cutoff / rate) / c) * 2 / math.pi
    _, h = sosfreqz(butter(order, wd, output="sos"), worN=np.asarray(f, float), fs=rate)
    return np.abs(h) ** 2


@dataclass(frozen=True)
class Cycle:
    """One squat of a recording: times in the recording's clock, depth = peak knee flexion."""

    index: int  # 1-based
    start: float
    end: float
    depth_deg: float

    @property
    def duration(self) -> float:
        return self.end - self.start


def segment(t: np.ndarray, knee_deg: np.ndarray, min_depth: float) -> list[Cycle]:
    """Squat cycles at the knee-flexion peaks at least ``min_depth`` above the standing
    knee on both sides (``scipy.signal.find_peaks`` prominence, peaks at least
    :data:`MIN_CYCLE_S` apart); a cycle runs from the middle of the standing stretch
    before its peak to the middle of the one after (the file's ends for the first and
    last), a standing stretch being where the knee is within 10 % of the squat's depth of
    its lowest flexion between the peaks."""
    if len(t) < 3:
        return []
    rate = (len(t) - 1) / (t[-1] - t[0])
    peaks, _ = find_peaks(knee_deg, prominence=min_depth, distance=max(1, int(MIN_CYCLE_S * rate)))
    cuts = [0]
    for a, b in itertools.pairwise(peaks):
        seg = knee_deg[a:b + 1]
        lo = float(seg.min())
        depth = min(knee_deg[a], knee_deg[b]) - lo
        near = np.flatnonzero(seg <= lo + 0.1 * depth)
        cuts.append(a + round((near[0] + near[-1]) / 2))
    cuts.append(len(t) - 1)
    return [Cycle(k + 1, float(t[cuts[k]]), float(t[cuts[k + 1]]), float(knee_deg[p]))
            for k, p in enumerate(peaks)]


@dataclass
class Recording:
    """A validated, filtered recording in exo's convention: angles on a uniform grid at the
    control step ``h`` (rad), their derivatives, its cycles and what was noted on the way."""

    path: Path
    sha256: str
    model: str
    columns: dict[str, str]  # exo angle → the file column(s) it came from
    rate_hz: float
    h: float
    t: np.ndarray
    theta: np.ndarray
    dtheta: np.ndarray
    ddtheta: np.ndarray
    foot_tilt_deg: float
    cycles: list[Cycle]  # times in the file's clock
    notes: list[str]
    t0: float = 0.0  # the file's first time: t = 0 of the resampled grid
    rows: int = 0  # the file's data rows

    def span(self, cycle: int | None) -> tuple[int, int]:
        """Grid indices ``[a, b]`` of cycle ``cycle`` (1-based), or of the whole file."""
        if cycle is None:
            return 0, len(self.t) - 1
        if not self.cycles:
            raise MotionError(f"{self.path}: no squat cycle found (knee-flexion peaks of at "
                              "least motion.min_depth_deg); use the whole file")
        if not 1 <= cycle <= len(self.cycles):
            raise MotionError(f"{self.path}: cycle {cycle} does not exist (cycles 1–"
                              f"{len(self.cycles)} found)")
        c = self.cycles[cycle - 1]
        a = round((c.start - self.t0) / self.h)
        return a, min(len(self.t) - 1, round((c.end - self.t0) / self.h))

    def trajectory(self, cycle: int | None = None) -> RecordedTrajectory:
        a, b = self.span(cycle)
        return RecordedTrajectory(self.theta[a:b + 1], self.dtheta[a:b + 1],
                                  self.ddtheta[a:b + 1], self.h)


def load_recording(path: str | Path, cfg: Motion, *, height: float, step: float,
                   lower_deg, upper_deg, units: str | None = None) -> Recording:
    """Read, validate, convert, filter, resample at ``step`` and segment ``path`` for a body
    of ``height`` m within the joint limits ``lower_deg``/``upper_deg`` (exo's θ, degrees).
    Raises :class:`MotionError` (one line: file, column, line) on the first problem."""
    path = Path(path)
    table = read_table(path, units or cfg.units)
    return _process(table, cfg, height, step, np.asarray(lower_deg, float),
                    np.asarray(upper_deg, float), file_sha256(path))


def _process(table: MotionTable, cfg: Motion, height: float, step: float, lower: np.ndarray,
             upper: np.ndarray, sha: str) -> Recording:
    path, t, notes = table.path, table.time, table.notes
    if len(t) < 6:
        raise file_error(path, f"{len(t)} rows: too short (at least 6, and a squat's worth)")
    if not np.all(np.isfinite(t)):
        r = int(np.flatnonzero(~np.isfinite(t))[0])
        raise file_error(path, f"column 'time', line {table.line(r)}: not a number")
    dt = np.diff(t)
    if np.any(dt <= 0):
        r = int(np.flatnonzero(dt <= 0)[0]) + 1
        raise file_error(path, f"column 'time', line {table.line(r)}: time goes "
                    f"{'backwards' if dt[r - 1] < 0 else 'nowhere'} ({t[r - 1]:g} s then {t[r]:g} s)")
    rate = 1.0 / float(np.median(dt))
    if rate < cfg.min_rate_hz * (1 - 1e-6):  # 50 Hz is 1 / 0.02 s, to rounding
        raise file_error(path, f"column 'time': sampled at {rate:.1f} Hz, below motion.min_rate_hz "
                    f"= {cfg.min_rate_hz:g} Hz: record faster, or lower motion.min_rate_hz "
                    "(the 6 Hz filter needs at least 4 samples per period)")
    jumps = np.flatnonzero(dt > 1.5 / rate)
    if jumps.size:
        r = int(jumps[np.argmax(dt[jumps])])
        if dt[r] > cfg.max_gap_s:
            raise file_error(path, f"column 'time', lines {table.line(r)}–{table.line(r + 1)}: "
                        f"{dt[r]:.3f} s without a sample (more than motion.max_gap_s = "
                        f"{cfg.max_gap_s:g} s)")
        notes.append(f"{jumps.size} gap(s) in time (dropped frames, up to {dt[r]:.3f} s) "
                     "interpolated")
    model, cmap = _model_of(table, cfg)
    side = cfg.side
    src: dict[str, str] = {}
    raw: dict[str, np.ndarray] = {}
    for key in ("ankle_dorsiflexion", "knee_flexion", "hip_flexion", "pelvis_tilt",
                "lumbar_extension"):
        entry = getattr(cmap, key)
        if entry is None:
            continue
        if key == "lumbar_extension" and entry.column.format(side="r") not in table.columns:
            notes.append(f"no {entry.column!r} column: the trunk is "
                         + ("the pelvis" if cmap.pelvis_tilt else "the thigh's less the hip flexion"))
            continue
        vals, name = _column(table, entry, side)
        raw[key] = _fill_gaps(path, t, vals, name, cfg.max_gap_s, table.first_line, notes)
        src[key] = name
    # uniform grid at the file's rate, then the zero-lag filter
    n = math.floor((t[-1] - t[0]) * rate + 1e-9) + 1
    grid = t[0] + np.arange(n) / rate
    X = np.column_stack([np.interp(grid, t, raw[k]) for k in raw])
    if cfg.cutoff_hz is not None:
        if cfg.cutoff_hz >= 0.45 * rate:
            raise MotionError(f"motion.cutoff_hz: {cfg.cutoff_hz:g} Hz is not below 0.45 × the "
                              f"file's {rate:.0f} Hz ({path})")
        pad = 3 * (2 * ((cfg.filter_order + 1) // 2) + 1)
        if n <= pad:
            raise file_error(path, f"{n} samples: too short to filter (more than {pad} needed)")
        X = lowpass(X, rate, cfg.cutoff_hz, cfg.filter_order)
    ang = {k: X[:, i] for i, k in enumerate(raw)}
    span = max(float(np.ptp(v)) for v in ang.values())
    if table.in_degrees and span < 3.5:
        notes.append(f"every angle read stays within {span:.2f}°: radians labelled as degrees? "
                     "(inDegrees, --units)")
    th1 = 90.0 - ang["ankle_dorsiflexion"]
    th2 = ang["knee_flexion"]
    lumbar = ang.get("lumbar_extension", 0.0)
    if "pelvis_tilt" in ang:
        th3 = 90.0 + ang["pelvis_tilt"] + lumbar - th1 - th2
        foot = ang["pelvis_tilt"] + ang["hip_flexion"] - th2 + ang["ankle_dorsiflexion"]
        tilt = float(np.max(np.abs(foot - foot[0])))
    else:
        th3 = lumbar - ang["hip_flexion"]
        tilt = math.nan
    theta_deg = np.column_stack([th1, th2, th3])
    trunk = [src[k] for k in ("pelvis_tilt", "lumbar_extension") if k in src]
    who = (src["ankle_dorsiflexion"], src["knee_flexion"],
           ", ".join(trunk) if "pelvis_tilt" in src else ", ".join([src["hip_flexion"], *trunk]))
    _check_limits(table, grid, theta_deg, lower, upper, who)
    ratio = _check_reach(table, grid, theta_deg, height, who)
    if ratio is not None and abs(ratio - 1) > 0.25:
        notes.append(f"the pelvis drops {ratio:.2f} × what the hip of a {height:g} m body's chain "
                     "does at these angles (the pelvis origin sits a few cm from the hips and "
                     f"drops more as it tilts): is {height:g} m the subject's height?")
    if tilt == tilt and tilt > cfg.max_foot_tilt_deg:
        notes.append(f"the foot tilts up to {tilt:.1f}° from its first pose (heel lift?): exo's "
                     "foot is flat; the trunk is taken from the pelvis")
    # a quintic spline through the filtered samples: θ, θ̇, θ̈ at the control step
    spl = make_interp_spline(grid - grid[0], np.radians(theta_deg), k=5)
    m = math.floor((grid[-1] - grid[0]) / step + 1e-9) + 1
    tt = np.arange(m) * step
    cycles = segment(grid, th2, cfg.min_depth_deg)  # in the file's own clock
    return Recording(path, sha, model, {"theta1": who[0], "theta2": who[1], "theta3": who[2]},
                     rate, step, tt, spl(tt), spl(tt, 1), spl(tt, 2), tilt, cycles, notes,
                     float(grid[0]), len(t))


def _check_limits(table: MotionTable, grid, theta_deg, lower, upper, who) -> None:
    names = ("θ1 (shank)", "θ2 (knee)", "θ3 (hip)")
    for j in range(3):
        out = np.flatnonzero((theta_deg[:, j] < lower[j]) | (theta_deg[:, j] > upper[j]))
        if out.size:
            r = _file_row(table, grid[out[0]])
            raise file_error(table.path, f"column {who[j]!r}, line {table.line(r)}: {names[j]} = "
                        f"{theta_deg[out[0], j]:.1f}° outside the joint limits [{lower[j]:g}°, "
                        f"{upper[j]:g}°] (simulation.joint_lower_deg/upper_deg; units or sign "
                        "wrong?)")


def _check_reach(table: MotionTable, grid, theta_deg, height: float, who) -> float | None:
    """The chain's knee, hip and head above the floor; and, when the file has the pelvis
    height, a pelvis that never drops (from its first sample: a capture frame's origin need
    not be on the floor) further than this body's hip stands above the floor.  Returns the
    file's pelvis drop over the chain's hip drop at the chain's lowest hip (None without a
    squat or a pelvis height), for a note."""
    _, y = chain_points(np.radians(theta_deg), height)
    low = np.flatnonzero(np.any(y < -ANKLE_HEIGHT * height, axis=1))
    if low.size:
        r = _file_row(table, grid[low[0]])
        j = int(np.argmax(y[low[0]] < -ANKLE_HEIGHT * height))
        point = ("knee", "hip", "shoulder")[j]
        raise file_error(table.path, f"column {who[j]!r}, line {table.line(r)}: the pose puts the "
                    f"three-link chain's {point} below the floor for a {height:g} m body")
    ty = table.columns.get("pelvis_ty")
    if ty is None or not np.all(np.isfinite(ty)):
        return None
    drop = float(ty[0]) - ty
    r = int(np.argmax(drop))
    floor = float(y[0, 1]) + ANKLE_HEIGHT * height  # the chain's standing hip above the floor
    if drop[r] > floor:
        raise file_error(table.path, f"column 'pelvis_ty', line {table.line(r)}: the pelvis drops "
                    f"{drop[r]:.3f} m below its first sample, further than the hip of a "
                    f"{height:g} m body stands above the floor ({floor:.3f} m): not a pose that "
                    f"body reaches; is the height right (about {height * drop[r] / floor * 1.3:.2f} m "
                    "or more)?")
    k = int(np.argmin(y[:, 1]))  # the chain's lowest hip
    chain = float(y[0, 1] - y[k, 1])
    if chain <= MIN_DROP_M:
        return None
    return float(np.interp(grid[0], table.time, ty) - ty[_file_row(table, grid[k])]) / chain


def _file_row(table: MotionTable, t: float) -> int:
    return int(np.clip(np.searchsorted(table.time, t), 0, len(table.time) - 1))


# -- the reference ------------------------------------------------------------------------


class RecordedTrajectory:
    """A recorded squat as a reference: θ, θ̇, θ̈ at nodes every ``h`` seconds from t = 0,
    interpolated between them by quintic Hermite polynomials (so the three stay consistent
    and continuous); before 0 and after the end it holds the first and last pose."""

    def __init__(self, theta, dtheta, ddtheta, h: float):
        self.h = float(h)
        self.p, self.m, self.a = (np.ascontiguousarray(v, float) for v in (theta, dtheta, ddtheta))
        self.n = len(self.p)
        self.cycle_time = (self.n - 1) * self.h

    def evaluate(self, t: np.ndarray):
        t = np.asarray(t, float)
        x = np.clip(t / self.cycle_time, 0.0, 1.0)
        th, d1, d2 = hermite5(self.p, self.m * self.cycle_time,
                              self.a * self.cycle_time ** 2, x)
        held = (t < 0) | (t > self.cycle_time)
        d1[held], d2[held] = 0.0, 0.0
        return th, d1 / self.cycle_time, d2 / self.cycle_time ** 2

    def key_postures(self) -> np.ndarray:
        """Standing (the first pose), halfway down and the deepest pose (3, 3), rad."""
        k = int(np.argmax(self.p[:, 1]))
        return self.p[[0, k // 2, k]]


# -- writing ------------------------------------------------------------------------------


@lru_cache(maxsize=16)
def _cached(path: str, sha: str, cfg: Motion, height: float, step: float, lower, upper,
            units: str | None) -> Recording:
    """The recording of ``path`` (its content ``sha``) with these settings, once per process."""
    return _process(read_table(path, units or cfg.units), cfg, height, step, np.asarray(lower),
                    np.asarray(upper), sha)


_PRELOADED: dict[tuple, RecordedTrajectory] = {}
"""References resolved elsewhere (:func:`preload`), by (spec, height, step)."""


def preload(refs: dict[tuple, RecordedTrajectory]) -> None:
    """Use these references (by (spec, height, step)) instead of reading their files: what a
    worker process gets from the process that made the plan and hashed the files."""
    _PRELOADED.update(refs)


def recorded_references(cfg, specs) -> dict[tuple, RecordedTrajectory]:
    """The recorded references of these planned runs (:class:`exo.data.plan.RunSpec`), by
    (spec, height, step), resolved here for :func:`preload`."""
    sim = cfg.simulation
    return {(s.recorded, float(s.height), float(s.control_step)): recorded_trajectory(
        s.recorded, cfg.motion, height=s.height, step=s.control_step,
        lower_deg=sim.joint_lower_deg, upper_deg=sim.joint_upper_deg)
        for s in specs if s.recorded}


def recorded_trajectory(spec: str, cfg: Motion, *, height: float, step: float, lower_deg,
                        upper_deg) -> RecordedTrajectory:
    """The reference of ``FILE`` (the whole recording) or ``FILE:CYCLE`` (one squat, 1-based),
    built once per process for the same file content and settings (or preloaded)."""
    pre = _PRELOADED.get((spec, float(height), float(step)))
    if pre is not None:
        return pre
    file, cycle = parse_reference(spec)
    return _recording(file, cfg, height, step, lower_deg, upper_deg).trajectory(cycle)


def _recording(file: Path, cfg: Motion, height: float, step: float, lower_deg,
               upper_deg) -> Recording:
    """``file``'s recording, cached per process by its content and the settings."""
    return _cached(str(file), file_sha256(file), cfg, float(height), float(step),
                   tuple(map(float, lower_deg)), tuple(map(float, upper_deg)), None)


def check_references(cfg, where: tuple[str, ...] = ("simulate", "evaluation", "dataset")) -> list[str]:
    """Load every recorded squat the config names in ``where`` (``simulate.reference``,
    ``evaluation.recorded``, ``dataset.recorded``) for its body and control steps, so a bad
    file is one line before any work; returns the notes made on the way (interpolated
    gaps, the model chosen, a tilting foot), one line each, naming the file."""
    sim = cfg.simulation
    jobs: list[tuple[str, float, float]] = []
    if "simulate" in where and cfg.simulate.reference:
        jobs.append((cfg.simulate.reference, cfg.simulate.body.height, cfg.simulate.control_step))
    if "evaluation" in where:
        jobs += [(reference_spec(e), e.body.height, cfg.evaluation.control_step)
                 for e in cfg.evaluation.recorded]
    if "dataset" in where:
        jobs += [(reference_spec(e), e.body.height, h) for e in cfg.dataset.recorded
                 for h in cfg.dataset.control_steps]
    notes: list[str] = []
    for spec, height, step in jobs:
        file, cycle = parse_reference(spec)
        rec = _recording(file, cfg.motion, height, step, sim.joint_lower_deg, sim.joint_upper_deg)
        rec.span(cycle)
        notes += [f"{file}: {n}" for n in rec.notes if f"{file}: {n}" not in notes]
    return notes


def reference_spec(entry) -> str:
    """A ``Recorded`` entry as a ``FILE[:CYCLE]`` reference."""
    return entry.file + (f":{entry.cycle}" if entry.cycle else "")
