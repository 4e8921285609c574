"""``exo motion import FILE``: a recorded squat, validated and converted, as an artifact.

Layout under ``<artifacts>/motion/<hash>/`` (``hash`` covers the file's SHA-256, the
``motion`` section, the joint limits, the body's height and the step)::

    reference.h5   t (s), theta, dtheta, ddtheta (N, 3; rad, rad/s, rad/s²; exo's θ1 θ2 θ3)
                   at the control step, filtered; /cycles: index, start, end, depth_deg;
                   attrs: source, sha256, model, side, columns, rate_hz, notes
    reference.mot  the same angles as an OpenSim motion (``motion.export_model``)
    summary.json   what ``exo motion show FILE`` prints: the file, the model, the cycles, the notes

``exo simulate --reference``, ``evaluation.recorded`` and ``dataset.recorded`` read the
motion file itself (checked the same way, cached by its content); this artifact is the
record of what exo made of it.
"""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np

from exo.motion.files import write_mot
from exo.motion.recorded import Recording, load_recording
from exo.pipeline.load import ExoConfig
from exo.pipeline.stage_graph import MOTION

MOTION_FORMAT = 1


def load(cfg: ExoConfig, file: Path, height: float, step: float,
         units: str | None = None) -> Recording:
    sim = cfg.simulation
    return load_recording(file, cfg.motion, height=height, step=step, units=units,
                          lower_deg=sim.joint_lower_deg, upper_deg=sim.joint_upper_deg)


def summary(rec: Recording, mass: float | None, height: float) -> dict:
    th = np.degrees(rec.theta)
    return {
        "file": str(rec.path), "sha256": rec.sha256, "model": rec.model,
        "columns": rec.columns, "rate_hz": rec.rate_hz, "step": rec.h,
        "duration": float(rec.t[-1]), "samples": len(rec.t), "rows": rec.rows, "t0": rec.t0,
        "body": {"mass": mass, "height": height},
        "range_deg": {k: [float(th[:, j].min()), float(th[:, j].max())]
                      for j, k in enumerate(("theta1", "theta2", "theta3"))},
        "foot_tilt_deg": None if rec.foot_tilt_deg != rec.foot_tilt_deg else rec.foot_tilt_deg,
        "cycles": [{"index": c.index, "start": c.start, "end": c.end, "duration": c.duration,
                    "depth_deg": c.depth_deg} for c in rec.cycles],
        "notes": rec.notes,
    }


def run(cfg: ExoConfig, file: Path, *, height: float, mass: float | None, step: float,
        units: str | None = None, root: Path | None = None, force: bool = False) -> tuple[Path, dict, dict]:
    """Import ``file``; return the artifact folder, its manifest and the summary."""
    rec = load(cfg, file, height, step, units)  # every check before the store is touched
    key = MOTION.key(cfg, sha256=rec.sha256, file=str(file), height=height, mass=mass, step=step,
                     units=units, format=MOTION_FORMAT)
    info = summary(rec, mass, height)
    with MOTION.open(key, root) as stage:
        if (cached := stage.cached(force)) is not None:
            return stage.folder, cached, info
        stage.begin()

        def build(tmp: Path) -> dict:
            with h5py.File(tmp / "reference.h5", "w") as f:
                for name in ("t", "theta", "dtheta", "ddtheta"):
                    f.create_dataset(name, data=getattr(rec, name), compression="gzip")
                g = f.create_group("cycles")
                for k in ("index", "start", "end", "depth_deg"):
                    g.create_dataset(k, data=np.array([c[k] for c in info["cycles"]], float))
                for k in ("file", "sha256", "model", "rate_hz"):
                    f.attrs[k] = info[k]
                f.attrs["side"] = cfg.motion.side
                f.attrs["columns"] = json.dumps(rec.columns)
                f.attrs["notes"] = json.dumps(rec.notes)
            write_mot(tmp / "reference.mot", rec.t, rec.theta, None, cfg.motion.export_model,
                      height, name=f"exo import of {Path(file).name}")
            (tmp / "summary.json").write_text(json.dumps(info, indent=2))
            return {"source": str(file), "sha256": rec.sha256, "cycles": len(rec.cycles)}

        return stage.folder, stage.publish(build, cfg=cfg), info
