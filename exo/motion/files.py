"""Motion files: the coordinate maps of the OpenSim models people use, a ``.mot``/``.sto``
or CSV file read as a table (its header, columns and units, every malformed line one
error naming the file and the line), and a run written back as an OpenSim ``.mot`` (the
human and the exoskeleton under the model's coordinate names, the pelvis from the chain's
forward kinematics, :func:`chain_points`).  The conversion to exo's
angles and its sign conventions are :mod:`exo.motion.recorded`'s (docs/motion.md)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from exo.config.references import (  # noqa: F401  (the names of a recorded squat, re-exported)
    MotionError,
    file_error,
    file_sha256,
    parse_reference,
    reference_label,
)
from exo.config.schema import CoordinateMap, MapEntry
from exo.model.chain import WINTER_LENGTH

ANKLE_HEIGHT = 0.039
"""Ankle joint above the floor, fraction of height (Winter 2009, Fig. 4.1)."""


def _builtin(knee_sign: int) -> CoordinateMap:
    return CoordinateMap(
        ankle_dorsiflexion=MapEntry(column="ankle_angle_{side}"),
        knee_flexion=MapEntry(column="knee_angle_{side}", sign=knee_sign),
        hip_flexion=MapEntry(column="hip_flexion_{side}"),
        pelvis_tilt=MapEntry(column="pelvis_tilt"),
        lumbar_extension=MapEntry(column="lumbar_extension"))


MODELS: dict[str, CoordinateMap] = {
    "gait2392": _builtin(-1), "gait2354": _builtin(-1),
    "rajagopal": _builtin(1), "lai_uhlrich": _builtin(1),
}
"""The coordinate maps of the OpenSim models people use (knee flexion negative in gait23xx,
positive in Rajagopal 2015 and LaiUhlrich 2022)."""


@dataclass
class MotionTable:
    """A motion file as read: its time, its columns (file units) and its header."""

    path: Path
    time: np.ndarray
    columns: dict[str, np.ndarray]
    in_degrees: bool
    header: dict[str, str]
    first_line: int  # file line (1-based) of the first data row
    kind: str
    notes: list[str] = field(default_factory=list)

    def line(self, row: int) -> int:
        return self.first_line + int(row)


def _split(line: str, sep: str | None) -> list[str]:
    """The fields of a line, stripped, and unquoted when a spreadsheet quoted them."""
    out = [f.strip() for f in (line.split(sep) if sep else line.split())]
    return [f[1:-1].strip() if len(f) >= 2 and f[0] == f[-1] and f[0] in "\"'" else f for f in out]


def _count_problem(fields: list[str], n: int, last: bool) -> str:
    """Why a row has the wrong number of fields, in words."""
    if len(fields) == 1 and not fields[0]:
        return "an empty line among the data"
    if len(fields) > n and not any(fields[n:]):
        return f"{len(fields)} values for {n} columns: a separator at the end of the line"
    if len(fields) < n and last:
        return f"{len(fields)} values for {n} columns: the last line is cut off"
    return f"{len(fields)} values for {n} columns"


def _unit_of(name: str) -> tuple[str, str | None]:
    """``'knee [deg]'`` → ``('knee', 'deg')``; a name without a unit → ``(name, None)``."""
    for o, c in (("[", "]"), ("(", ")")):
        if name.endswith(c) and o in name:
            base, unit = name[:name.rindex(o)].strip(), name[name.rindex(o) + 1:-1].strip().lower()
            if unit in ("deg", "degree", "degrees", "rad", "radian", "radians", "s", "sec"):
                return base, unit[:3]
            if unit in ("m", "mm", "cm", "n", "nm", "n·m", "n.m", "hz"):
                return base, unit  # not an angle's: named, not counted for the units
    return name, None


def read_table(path: str | Path, units: str | None = None) -> MotionTable:
    """Read an OpenSim ``.mot``/``.sto`` (header up to ``endheader``, tab- or
    space-separated, a ``time`` column) or a CSV with named columns (``,`` or ``;``, a BOM
    accepted; ``# key=value`` lines before the names are its header).  Units come from
    ``units`` (``deg``/``rad``), else the header's ``inDegrees``, else the columns' own
    ``[deg]``/``[rad]`` suffixes; none of them is an error."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise file_error(path, "no such file") from None
    except IsADirectoryError:
        raise file_error(path, "is a folder, not a motion file") from None
    except PermissionError:
        raise file_error(path, "cannot be read: permission denied") from None
    except UnicodeDecodeError:
        raise file_error(path, "not a text file (not UTF-8): a motion file is text") from None
    lines = text.splitlines()
    kind = path.suffix.lower().lstrip(".")
    if kind == "txt" and any(ln.strip().lower() == "endheader" for ln in lines[:100]):
        kind = "mot"  # an OpenSim file saved as .txt
    if kind not in ("mot", "sto", "csv", "txt"):
        raise file_error(path, f"unknown motion format {path.suffix!r}: expected .mot, .sto or .csv")
    if not any(ln.strip() for ln in lines):
        raise file_error(path, "the file is empty")
    header: dict[str, str] = {}
    i = 0
    if kind in ("mot", "sto"):
        end = next((k for k, ln in enumerate(lines) if ln.strip().lower() == "endheader"), None)
        if end is None:
            raise file_error(path, "no 'endheader' line: not an OpenSim .mot/.sto file")
        for ln in lines[:end]:
            if "=" in ln:
                k, v = ln.split("=", 1)
                header[k.strip()] = v.strip()
        i = end + 1
    else:
        while i < len(lines) and (not lines[i].strip() or lines[i].lstrip().startswith("#")):
            body = lines[i].lstrip("# ").strip()
            if "=" in body:
                k, v = body.split("=", 1)
                header[k.strip()] = v.strip()
            i += 1
    while i < len(lines) and not lines[i].strip():
        i += 1
    if i >= len(lines):
        raise file_error(path, "no column names after the header")
    names_line = lines[i]
    if kind in ("mot", "sto"):
        sep = "\t" if "\t" in names_line else None
    else:
        seps = [s for s in (",", ";", "\t") if s in names_line]
        if len(seps) != 1:
            raise file_error(path, f"line {i + 1}: cannot tell the separator of the column names "
                        f"({'none of , ; tab' if not seps else ' and '.join(map(repr, seps))} "
                        "found): use one of , ; or tab")
        sep = seps[0]
    names = _split(names_line, sep)
    first = i + 2
    rows = [ln for ln in lines[i + 1:]]
    while rows and not rows[-1].strip():
        rows.pop()
    if not rows:
        raise file_error(path, "no data rows")
    if sep == ";" and any("," in r for r in rows[:50]):
        raise file_error(path, f"line {first}: ';'-separated with ',' in the values (decimal "
                    "commas?) is ambiguous: write '.' decimals")
    data = np.empty((len(rows), len(names)))
    for r, ln in enumerate(rows):
        fields = _split(ln, sep)
        if len(fields) != len(names):
            raise file_error(path, f"line {first + r}: " + _count_problem(fields, len(names),
                                                                     r == len(rows) - 1))
        try:
            data[r] = [float(f) if f else math.nan for f in fields]
        except ValueError:
            bad = next(f for f in fields if f and not _is_float(f))
            col = names[fields.index(bad)]
            raise file_error(path, f"column {col!r}, line {first + r}: {bad!r} is not a number") from None
    units_by_suffix = set()
    clean = []
    for n in names:
        base, unit = _unit_of(n)
        clean.append(base)
        if unit in ("deg", "rad") and base.lower() != "time":
            units_by_suffix.add(unit)
    lower = [n.lower() for n in clean]
    if "time" not in lower:
        raise file_error(path, f"no 'time' column (columns found: {', '.join(clean)})")
    if len(set(clean)) != len(clean):
        dup = next(n for n in clean if clean.count(n) > 1)
        raise file_error(path, f"column {dup!r} appears twice")
    in_degrees = _units(path, units, header, units_by_suffix)
    t = data[:, lower.index("time")]
    cols = {n: data[:, k] for k, n in enumerate(clean) if k != lower.index("time")}
    return MotionTable(path, t, cols, in_degrees, header, first, kind)


def _is_float(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def _units(path: Path, units: str | None, header: dict[str, str], suffixes: set[str]) -> bool:
    """Degrees or not: the file's own word (inDegrees, the names' units), else ``units``;
    a ``units`` that contradicts the file is an error, not an override."""
    flag = {k.lower(): v for k, v in header.items()}.get("indegrees")
    said = None
    if flag is not None:
        if flag.lower() not in ("yes", "no"):
            raise file_error(path, f"inDegrees={flag}: must be yes or no")
        said, where = flag.lower() == "yes", f"inDegrees={flag}"
    elif len(suffixes) == 1:
        unit = suffixes.pop()
        said, where = unit == "deg", f"its column names' [{unit}]"
    elif len(suffixes) > 1:
        raise file_error(path, "columns in both [deg] and [rad]: give the units (motion.units or --units)")
    if units is not None:
        if units not in ("deg", "rad"):
            raise MotionError(f"units: must be deg or rad (got {units!r})", argument="units")
        if said is not None and said != (units == "deg"):
            raise file_error(path, f"the file says {where}, the units given say {units}: leave "
                        "--units (motion.units) out, or correct the file")
        return units == "deg"
    if said is not None:
        return said
    raise file_error(path, "no inDegrees in the header and no unit in the column names: say whether "
                "the angles are in degrees or radians (motion.units or --units deg|rad)")


def chain_points(theta: np.ndarray, height: float) -> tuple[np.ndarray, np.ndarray]:
    """The knee, hip and shoulder of the three-link chain of a ``height`` m body at the
    angles ``theta`` (N, 3, rad), the ankle at the origin: x and y, each (N, 3), m."""
    return link_points(theta, np.array(WINTER_LENGTH) * height)


def link_points(theta: np.ndarray, lengths) -> tuple[np.ndarray, np.ndarray]:
    """The knee, hip and shoulder of a three-link chain with links ``lengths`` (3, m) at
    the angles ``theta`` (N, 3, rad; SPEC §1: φ_i = θ_1 + … + θ_i), the ankle at the
    origin: x and y, each (N, 3), m."""
    L = np.asarray(lengths, dtype=float)
    phi = np.cumsum(theta, axis=1)
    return np.cumsum(L * np.cos(phi), axis=1), np.cumsum(L * np.sin(phi), axis=1)


def opensim_coordinates(theta: np.ndarray, model: str, height: float) -> dict[str, np.ndarray]:
    """exo's angles (N, 3, rad) as the coordinates of ``model`` (degrees; both legs alike,
    the trunk as the pelvis with a straight lumbar spine) and the pelvis position that keeps
    the ankle at the origin (m, ``pelvis_tx``/``pelvis_ty``: the chain's hip, the floor
    :data:`ANKLE_HEIGHT` below the ankle)."""
    cmap = MODELS[model]
    d = np.degrees(theta)
    ankle = 90.0 - d[:, 0]
    knee = d[:, 1]
    trunk = d.sum(axis=1) - 90.0
    hip = d[:, 0] + d[:, 1] - 90.0 - trunk
    x, y = chain_points(theta, height)
    out = {"pelvis_tilt": trunk, "pelvis_tx": x[:, 1], "pelvis_ty": y[:, 1] + ANKLE_HEIGHT * height}
    for side in ("r", "l"):
        out[cmap.hip_flexion.column.format(side=side)] = hip
        out[cmap.knee_flexion.column.format(side=side)] = cmap.knee_flexion.sign * knee
        out[cmap.ankle_dorsiflexion.column.format(side=side)] = ankle
    out["lumbar_extension"] = np.zeros(len(d))
    return out


def write_mot(path: str | Path, t: np.ndarray, human: np.ndarray, robot: np.ndarray | None,
              model: str, height: float, name: str = "exo") -> Path:
    """Write a run as an OpenSim ``.mot`` (degrees; metres for the pelvis translations):
    the human under ``model``'s coordinate names, the exoskeleton's under the same names
    prefixed ``exo_``.  Written to a temporary file and renamed, so a reader never sees
    half of it."""
    path = Path(path)
    cols = opensim_coordinates(human, model, height)
    if robot is not None:
        cols.update({f"exo_{k}": v for k, v in opensim_coordinates(robot, model, height).items()})
    names = ["time", *cols]
    data = np.column_stack([t, *cols.values()])
    head = (f"{name}\nversion=1\nnRows={len(t)}\nnColumns={len(names)}\ninDegrees=yes\n"
            f"exoHeight={height:g}\nexoModel={model}\nendheader\n" + "\t".join(names) + "\n")
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as f:
        f.write(head)
        np.savetxt(f, data, fmt="%.8f", delimiter="\t")
    tmp.replace(path)
    return path


def write_run_mot(path: str | Path, run, model: str, height: float) -> Path:
    """A run's (:class:`exo.sim.simulator.RunResult`) human and exoskeleton angles as an OpenSim
    ``.mot``, up to a divergence; the human alone has no exoskeleton columns."""
    s = run.series
    ok = np.all(np.isfinite(s["theta_h"]), axis=1)
    robot = s.get("theta_r")
    if robot is not None and not np.all(np.isfinite(robot[ok])):
        robot = None
    return write_mot(path, s["t"][ok], s["theta_h"][ok], None if robot is None else robot[ok],
                     model, height, name=f"exo {run.controller}")
