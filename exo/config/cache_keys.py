"""Cache keys: the part of a resolved config a stage reads, and its content hash.

A stage's key is made from the fields it reads alone (:func:`stage_config`), so changing a
field another stage reads never invalidates its artifact (cache by content).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from exo.config import registry
from exo.config.references import file_sha256, parse_reference
from exo.config.schema import ExoConfig


def resolved_dict(cfg: ExoConfig) -> dict[str, Any]:
    """Plain JSON-able dict of every value (defaults included)."""
    return cfg.model_dump(mode="json")




SOLVER_MODE = ("nmpc.solver",)
"""Fields that change how a stage computes, not what: compiled or interpreted NMPC give the
same solutions (tests/test_nmpc.py), so they stay out of every cache key."""


OFF_WHEN_NULL = ("world",)
"""Sections that are left out of a key while they are null (off): adding one to what a
stage reads keeps every artifact made before it had the section."""

WITH_WORLD = ("nmpc.actuator_model",)
"""Fields that mean nothing without a world, so they are left out of a key while the
world is null."""

LEFT_OUT_AT = {"trajectories.family": "over_ankle", "trajectories.standing_com_offset": [0.0, 0.0],
               "simulate.reference": None, "evaluation.recorded": [], "dataset.recorded": [],
               "evaluation.controllers": None,
               "motion.export_model": "rajagopal", "dnn.kernel": "torch",
               "simulate.person": None, "evaluation.population.calibrate": False,
               "dataset.expert": "nmpc", "world.study.margins": False,
               "world.study.margin_controllers": None}
"""Fields left out of a key while they hold these values (what every config meant before
they existed), so the artifacts made before them stay valid."""

RECORDED = ("simulate.reference", "evaluation.recorded", "dataset.recorded")
"""Where a config names motion files: a key that holds one holds the ``motion`` section and
each file by its SHA-256, so editing a recording rebuilds what used it."""

WORLD_DRAWS = 2
"""How a world is drawn from its seed (exo.model.world.draw_world); in the key of every stage
that reads a world, so a change of the scheme never reuses rollouts drawn by another."""

NUMERICS = 2
"""How the plant and the NMPC compute: absent from the keys made before it, the
Lagrangian's symbolic dynamics and CasADi's forward mode through the NMPC's whole
prediction; 2, the planar chain's closed form
(exo.model.chain.planar_terms) and forward sensitivities through the RK4.  The two differ in the
last bits of every evaluation, which a closed loop grows, so it is in the key of every
stage that simulates (every one that reads ``simulation``): no series computed one way is
reused for the other."""


def stage_config(cfg: ExoConfig, reads: tuple[str, ...],
                 ignores: tuple[str, ...] = ()) -> dict[str, Any]:
    """The part of the resolved config a stage reads: the sections or fields named in
    ``reads`` (dotted), less the fields in ``ignores`` (ones that change how, not what, it
    computes).  A stage's cache key and manifest are made from this alone, so changing a
    field another stage reads never invalidates its artifact."""
    full = resolved_dict(cfg)
    own_ignores = ignores  # the stage's own (LEFT_OUT_AT's are added below)
    out: dict[str, Any] = {}
    for path in reads:
        if path in OFF_WHEN_NULL and full.get(path) is None:
            continue
        if path == "world":
            out["world_draws"] = WORLD_DRAWS
        if path == "simulation":
            out["numerics"] = NUMERICS
        parts = path.split(".")
        src, dst = full, out
        for p in parts[:-1]:
            src = src[p]
            dst = dst.setdefault(p, {})
        dst[parts[-1]] = src[parts[-1]]
    if full.get("world") is None:
        ignores = (*ignores, *WITH_WORLD)
    for path, value in LEFT_OUT_AT.items():
        if _get(out, path, ...) == value:
            ignores = (*ignores, path)
    for path in ignores:
        *head, last = path.split(".")
        node = out
        for p in head:
            node = node.get(p, {})
        node.pop(last, None)
    _controllers_by_what_runs(out, full, own_ignores)
    if out.get("motion") == {}:  # its only field read was at its old value
        del out["motion"]
    if _motion_files(out):  # those the stage reads, after what it ignores
        out["motion"] = full["motion"]
        _by_content(out)
    if ("calibration" in out and "evaluation" in reads
            and not _get(full, "evaluation.population.calibrate", False)):
        del out["calibration"]  # the population reads it only when it calibrates its people
    sim = out.get("simulate")
    if isinstance(sim, dict) and isinstance(sim.get("person"), str) and Path(sim["person"]).is_file():
        sim["person"] = f"sha256:{file_sha256(sim['person'])}"  # a person file by its content
    return out


PAPER_EVALUATED = ["nmpc", "nmpc+pi", "pi", "nmpc-dnn", "hybrid"]
"""What ``exo evaluate`` ran on the unseen case before ``evaluation.controllers`` existed."""


def _runs(part: dict[str, Any], full: dict[str, Any]) -> set[str]:
    """The controllers a stage that reads ``part`` may run: the unseen case's and the
    population's (``evaluation``), the certified ones, the simulated one, DAgger's
    learner, the rollouts' expert."""
    names: set[str] = set()
    ev = part.get("evaluation")
    if isinstance(ev, dict):
        if "trajectory" in ev:  # the unseen case's section, read whole
            chosen = full["evaluation"].get("controllers")
            names |= set(registry.names(evaluated=True) if chosen is None else chosen)
        names |= set((ev.get("population") or {}).get("controllers") or [])
    for path in ("certify.controllers", "simulate.controller", "dagger.controller",
                 "dataset.expert"):
        value = _get(part, path)
        names |= set(value if isinstance(value, list) else [value] if value else [])
    return names


def _controllers_by_what_runs(out: dict[str, Any], full: dict[str, Any],
                              ignores: tuple[str, ...]) -> None:
    """A registered controller's section is in a key, whole, exactly when the stage may run
    that controller or one that reads the section (so a new default of its own moves the
    key); otherwise it is left out, as if it did not exist (adding a controller keeps every
    artifact made before it).  The
    unseen case's controllers are in the key as the list that runs, left out while that is
    :data:`PAPER_EVALUATED` (what every evaluation ran before the field existed)."""
    runs = _runs(out, full)
    specs = registry.controllers()
    needed = {path for name in runs if name in specs
              for path in ((specs[name].section,) if specs[name].section else ()) + specs[name].reads}
    for spec in specs.values():
        if spec.section is not None and spec.section in out and spec.section not in needed:
            del out[spec.section]
    ev = out.get("evaluation")
    if (isinstance(ev, dict) and "trajectory" in ev and "controllers" not in ev
            and "evaluation.controllers" not in ignores
            and full["evaluation"].get("controllers") is None):
        resolved = list(registry.names(evaluated=True))  # what null means today
        if resolved != PAPER_EVALUATED:
            ev["controllers"] = resolved


def _by_content(part: dict[str, Any]) -> None:
    """Each motion file of ``part`` named by its content (``sha256:…``) instead of its path,
    so a key never depends on where a checkout lies, and changes when a recording does."""
    sim = part.get("simulate")
    if isinstance(sim, dict) and sim.get("reference"):
        file, cycle = parse_reference(sim["reference"])
        sim["reference"] = f"sha256:{file_sha256(file)}" + (f":{cycle}" if cycle else "")
    for section in ("evaluation", "dataset"):
        for e in (part.get(section) or {}).get("recorded") or []:
            e["file"] = f"sha256:{file_sha256(e['file'])}"


def _get(d: dict, path: str, default: Any = None) -> Any:
    node: Any = d
    for p in path.split("."):
        if not isinstance(node, dict) or p not in node:
            return default
        node = node[p]
    return node


def _motion_files(part: dict[str, Any]) -> list[str]:
    """The motion files a stage's part of the config names, sorted."""
    files = set()
    for path in RECORDED:
        v = _get(part, path)
        if isinstance(v, str):
            files.add(str(parse_reference(v)[0]))
        elif isinstance(v, list):
            files.update(e["file"] for e in v)
    return sorted(files)


def content_hash(obj: Any, length: int = 16) -> str:
    """SHA-256 of sorted-key JSON, truncated; the key of every cached artifact."""
    blob = json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:length]
