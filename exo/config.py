"""Configuration: loading, dotted overrides, validation; the one import for config users.

The pipeline is deliberately split in steps:

1. :func:`read_yaml` reads a file with ``yaml.safe_load``;
2. :func:`apply_overrides` applies ``a.b.c=value`` overrides (values parsed as YAML);
3. :func:`validate` checks the tree against :class:`~exo.schema.ExoConfig` (unknown keys
   rejected, every problem reported as one line naming its dotted path), and
4. :func:`~exo.consistency.check_consistency` checks relations between fields in one place.

:func:`load_config` runs all four.  The schema lives in :mod:`exo.schema`, the cache keys
in :mod:`exo.cache_keys`; both are re-exported here, so ``from exo.config import X`` is the
one import a config user needs.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, ValidationError

from exo.cache_keys import content_hash, resolved_dict, stage_config
from exo.consistency import check_consistency
from exo.errors import ConfigError
from exo.schema import (
    Body,
    Brain,
    Case,
    Checks,
    ControllerName,
    Dagger,
    Dataset,
    Disturbance,
    DisturbanceTerm,
    Dnn,
    Evaluation,
    ExoConfig,
    Guard,
    Human,
    Hybrid,
    Nmpc,
    NonNegFloat,
    NonNegVec3,
    Plausibility,
    Population,
    PosFloat,
    PosVec3,
    Range,
    Report,
    Robot,
    Sampling,
    Simulation,
    Straps,
    Trajectories,
    Vec3,
)
from exo.stage_graph import SOLVER_MODE

__all__ = [
    "SOLVER_MODE", "Body", "Brain", "Case", "Checks", "ControllerName", "Dagger", "Dataset",
    "Disturbance", "DisturbanceTerm", "Dnn", "Evaluation", "ExoConfig", "Guard", "Human",
    "Hybrid", "Nmpc", "NonNegFloat", "NonNegVec3", "Plausibility", "Population", "PosFloat",
    "PosVec3", "Range", "Report", "Robot", "Sampling", "Simulation", "Straps", "Trajectories",
    "Vec3", "apply_overrides", "check_consistency", "content_hash", "load_config",
    "read_yaml", "resolved_dict", "stage_config", "validate",
]

OVERRIDE = "override"
"""The argument name of an override problem (:class:`~exo.errors.ConfigError`): a front
end shows its own option for it (the CLI's ``--set``)."""


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """``over`` on top of ``base``: mappings merge key by key, anything else replaces."""
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def read_yaml(path: str | Path, _seen: tuple[Path, ...] = ()) -> dict[str, Any]:
    """A config file as a tree; ``extends: other.yaml`` (relative to this file) starts
    from that file's tree and applies this one's keys on top (mappings merge, lists and
    values replace), so a variant states only what it changes."""
    path = Path(path)
    tree = _anchor_motion_files(_read_one(path), path.parent)
    base = tree.pop("extends", None)
    if base is None:
        return tree
    if not isinstance(base, str):
        raise ConfigError([f"{path}: extends: must be a file name (got {base!r})"])
    base_path = (path.parent / base).resolve()
    if base_path in _seen or base_path == path.resolve():
        raise ConfigError([f"{path}: extends: {base} makes a cycle"])
    return _merge(read_yaml(base_path, (*_seen, path.resolve())), tree)


def _anchor_motion_files(tree: dict[str, Any], folder: Path) -> dict[str, Any]:
    """A motion file named in a config file is relative to that file's folder (as
    ``extends`` is): made absolute here, before the files merge.  (Cache keys hold each
    file's content hash, never its path, so where a checkout lies changes no key.)"""
    def anchor(p):
        return p if not isinstance(p, str) or Path(p).is_absolute() else str((folder / p).resolve())

    sim = tree.get("simulate")
    if isinstance(sim, dict) and isinstance(sim.get("reference"), str):
        head, sep, tail = sim["reference"].rpartition(":")
        sim["reference"] = (anchor(head) + sep + tail if sep and tail.isdigit()
                            else anchor(sim["reference"]))
    for section in ("evaluation", "dataset"):
        entries = (tree.get(section) or {}).get("recorded") if isinstance(tree.get(section), dict) else None
        for e in entries if isinstance(entries, list) else []:
            if isinstance(e, dict) and "file" in e:
                e["file"] = anchor(e["file"])
    return tree


def _read_one(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise ConfigError([f"{path}: config file not found"])
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        line = getattr(getattr(exc, "problem_mark", None), "line", None)
        where = f" (line {line + 1})" if line is not None else ""
        raise ConfigError([f"{path}: not valid YAML{where}"]) from None
    if data is None:
        raise ConfigError([f"{path}: the file is empty; start from configs/paper.yaml"])
    if not isinstance(data, dict):
        raise ConfigError([f"{path}: top level must be a mapping of sections"])
    return data


def apply_overrides(tree: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """Return a copy of ``tree`` with ``a.b.c=value`` overrides applied (value as YAML)."""
    tree = json.loads(json.dumps(tree))
    for item in overrides:
        if "=" not in item:
            raise ConfigError([f"{OVERRIDE} {item!r}: expected KEY=VALUE, e.g. nmpc.du_max=4"],
                              argument=OVERRIDE)
        key, raw = item.split("=", 1)
        parts = key.strip().split(".")
        if not all(parts):
            raise ConfigError([f"{OVERRIDE} {item!r}: empty part in key {key!r}"], argument=OVERRIDE)
        try:
            value = yaml.safe_load(raw)
        except yaml.YAMLError:
            raise ConfigError([f"{OVERRIDE} {key}: value {raw!r} is not valid YAML"],
                              argument=OVERRIDE) from None
        node = tree
        for part in parts[:-1]:
            nxt = node.get(part)
            if nxt is None:
                nxt = node[part] = {}
            if not isinstance(nxt, dict):
                raise ConfigError([f"{OVERRIDE} {key}: {part!r} is a value, not a section"],
                                  argument=OVERRIDE)
            node = nxt
        node[parts[-1]] = value
    return tree


def _tuple_length(tree: dict[str, Any], loc: tuple) -> int | None:
    """Expected length of the fixed-size tuple field at ``loc`` (None if not one)."""
    model: Any = ExoConfig
    for part in loc:
        field = getattr(model, "model_fields", {}).get(part)
        if field is None:
            return None
        ann = field.annotation
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            model = ann
            continue
        args = getattr(ann, "__args__", ())
        if getattr(ann, "__origin__", None) is tuple and args and Ellipsis not in args:
            return len(args)
        return None
    return None


def _format_error(err: dict[str, Any], tree: dict[str, Any] | None = None) -> str:
    loc = ".".join(str(p) for p in err["loc"] if not str(p).startswith("function-"))
    msg = err["msg"]
    if err["type"] == "extra_forbidden":
        msg = "unknown key"
    elif err["type"] == "missing":
        msg = "required"
    elif err["type"] == "finite_number":
        msg = "must be a finite number"
    elif err["type"] == "value_error":  # our own validators' words (exo.schema)
        msg = str(err.get("ctx", {}).get("error", msg))
        return f"{loc or '<root>'}: {msg}"
    if err["type"] in ("missing", "too_long") and err["loc"]:
        # a short or long fixed-size list: name the list and the count, not item 2
        parent = err["loc"][:-1] if err["type"] == "missing" else err["loc"]
        n = _tuple_length(tree or {}, tuple(p for p in parent if isinstance(p, str)))
        if n is not None and all(isinstance(p, str) for p in parent):
            got = _lookup(tree or {}, parent)
            count = len(got) if isinstance(got, list | tuple) else "?"
            per = ", one per joint" if n == 3 else ""
            return f"{'.'.join(parent)}: expected {n} values{per} (got {count}: {got!r})"
    inp = err.get("input")
    quiet = err["type"] in ("extra_forbidden", "missing") or isinstance(inp, dict)
    shown = "" if quiet else f" (got {inp!r})"
    return f"{loc or '<root>'}: {msg}{shown}"


def _lookup(tree: Any, loc) -> Any:
    for part in loc:
        if not isinstance(tree, dict):
            return None
        tree = tree.get(part)
    return tree


def validate(tree: dict[str, Any]) -> ExoConfig:
    try:
        return ExoConfig.model_validate(tree)
    except ValidationError as exc:
        lines = list(dict.fromkeys(_format_error(e, tree) for e in exc.errors()))
        raise ConfigError(lines) from None


def load_config(path: str | Path, overrides: list[str] | None = None) -> ExoConfig:
    """Read, override, validate and cross-check a config file."""
    tree = apply_overrides(read_yaml(path), overrides or [])
    cfg = validate(tree)
    check_consistency(cfg)
    return cfg
