"""Configuration: loading, dotted overrides, validation; one import for a config's users.

The pipeline is deliberately split in steps:

1. :func:`read_yaml` reads a file with ``yaml.safe_load``;
2. :func:`apply_overrides` applies ``a.b.c=value`` overrides (values parsed as YAML);
3. :func:`validate` checks the tree against :class:`~exo.config.schema.ExoConfig` (unknown keys
   rejected, every problem reported as one line naming its dotted path), and
4. :func:`~exo.pipeline.consistency.check_consistency` checks relations between fields in one place.

:func:`load_config` runs all four.  The schema lives in :mod:`exo.config.schema`, the cache keys
in :mod:`exo.config.cache_keys`; both are re-exported here, so ``from exo.pipeline.load import X`` is the
one import a config user above the pipeline needs (the library's lower layers import the
schema and the keys from :mod:`exo.config` itself).
"""

from __future__ import annotations

import ast
import difflib
import functools
import inspect
import itertools
import json
import re
from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, ValidationError

from exo.config.cache_keys import content_hash, resolved_dict, stage_config
from exo.config.schema import (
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
from exo.core.errors import ConfigError
from exo.pipeline.consistency import check_consistency
from exo.pipeline.stage_graph import SOLVER_MODE

__all__ = [
    "SOLVER_MODE", "Body", "Brain", "Case", "Checks", "ControllerName", "Dagger", "Dataset",
    "Disturbance", "DisturbanceTerm", "Dnn", "Evaluation", "ExoConfig", "Guard", "Human",
    "Hybrid", "Nmpc", "NonNegFloat", "NonNegVec3", "Plausibility", "Population", "PosFloat",
    "PosVec3", "Range", "Report", "Robot", "Sampling", "Simulation", "Straps", "Trajectories",
    "Vec3", "apply_overrides", "check_consistency", "content_hash", "load_config",
    "read_yaml", "resolved_dict", "stage_config", "validate",
]

OVERRIDE = "override"
"""The argument name of an override problem (:class:`~exo.core.errors.ConfigError`): a front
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
    where = f"{path}, line {_line_of(path, 'extends')}"
    if not isinstance(base, str):
        raise ConfigError([f"{where}: extends: must be a file name (got {base!r})"])
    base_path = (path.parent / base).resolve()
    if base_path in _seen or base_path == path.resolve():
        raise ConfigError([f"{where}: extends: {base} makes a cycle"])
    if not base_path.is_file():
        raise ConfigError([f"{where}: extends: {base}: no such file {base_path} (a path in "
                           f"extends: is relative to the folder of the file it is in, "
                           f"{path.parent.resolve()})"])
    return _merge(read_yaml(base_path, (*_seen, path.resolve())), tree)


def _line_of(path: Path, key: str) -> int | str:
    """The line (from 1) of top-level ``key:`` in the file, ``?`` when not found."""
    try:
        for i, line in enumerate(path.read_text().splitlines(), 1):
            if re.match(rf"{re.escape(key)}\s*:", line):
                return i
    except OSError:
        pass
    return "?"


def config_files(path: str | Path) -> list[Path]:
    """The config file and every file it extends, the file itself first."""
    out, path = [], Path(path)
    while path.is_file() and path.resolve() not in out and len(out) < 32:
        out.append(path.resolve())
        try:
            base = (yaml.safe_load(path.read_text()) or {}).get("extends")
        except (OSError, yaml.YAMLError, AttributeError):
            break
        if not isinstance(base, str):
            break
        path = path.parent / base
    return out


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
    if isinstance(sim, dict) and isinstance(sim.get("person"), str):
        sim["person"] = anchor(sim["person"])
    for section in ("evaluation", "dataset"):
        entries = (tree.get(section) or {}).get("recorded") if isinstance(tree.get(section), dict) else None
        for e in entries if isinstance(entries, list) else []:
            if isinstance(e, dict) and "file" in e:
                e["file"] = anchor(e["file"])
    return tree


def _read_one(path: Path) -> dict[str, Any]:
    if path.is_dir():
        raise ConfigError([f"{path}: is a folder, not a config file (a YAML file such as "
                           "configs/paper.yaml)"])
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


def _model_at(loc) -> Any:
    """The schema class whose field ``loc`` names (list indices skipped), None if none."""
    model: Any = ExoConfig
    for part in loc:
        if not isinstance(part, str):
            continue
        field = getattr(model, "model_fields", {}).get(part)
        if field is None:
            return None
        model = _inner_model(field.annotation)
        if model is None:
            return None
    return model


def _inner_model(ann) -> Any:
    """The pydantic model in an annotation (``X``, ``X | None``, ``list[X]``), else None."""
    if isinstance(ann, type) and issubclass(ann, BaseModel):
        return ann
    for arg in getattr(ann, "__args__", ()) or ():
        found = _inner_model(arg)
        if found is not None:
            return found
    return None


@functools.cache
def _field_docs(model) -> dict[str, str]:
    """A schema class's attribute docstrings (the string under each field), by field."""
    out: dict[str, str] = {}
    for klass in reversed(model.__mro__):
        if not (isinstance(klass, type) and issubclass(klass, BaseModel)):
            continue
        try:
            body = ast.parse(inspect.getsource(klass)).body[0].body
        except (OSError, TypeError, SyntaxError, IndexError, AttributeError):
            continue
        for a, b in itertools.pairwise(body):
            if (isinstance(a, ast.AnnAssign) and isinstance(a.target, ast.Name)
                    and isinstance(b, ast.Expr) and isinstance(b.value, ast.Constant)
                    and isinstance(b.value.value, str)):
                out[a.target.id] = b.value.value
    return out


_UNIT = re.compile(r"^[A-Za-zµ°%·/²³^0-9()\-]{1,12}$")


def field_unit(loc) -> str | None:
    """The unit a field's docstring ends with (``"Standing height, m."`` → ``"m"``)."""
    names = [p for p in loc if isinstance(p, str)]
    if not names:
        return None
    parent = _model_at(tuple(names[:-1]))
    doc = _field_docs(parent).get(names[-1], "") if parent is not None else ""
    first = " ".join(doc.split()).split(";")[0].split(". ")[0].rstrip(".").strip()
    while re.search(r"\s*\([^()]*\)$", first):  # "…, s (exo simulate and exo bench)"
        first = re.sub(r"\s*\([^()]*\)$", "", first).rstrip(".").strip()
    unit = first.rsplit(",", 1)[-1].strip() if "," in first else ""
    return unit if _UNIT.match(unit) else None


_BOUND = {"less_than_equal": ("≤", "le"), "less_than": ("<", "lt"),
          "greater_than_equal": ("≥", "ge"), "greater_than": (">", "gt")}


def _range_message(err: dict[str, Any], loc: str) -> str:
    """A bound in the field's unit; a value a hundred times too large in metres (a height
    in cm) or a thousand in seconds (ms) is named as such."""
    sign, name = _BOUND[err["type"]]
    bound = (err.get("ctx") or {}).get(name)
    unit = field_unit(err["loc"])
    u = f" {unit}" if unit else ""
    got = err.get("input")
    text = f"{loc}: must be {sign} {bound:g}{u} (got {got!r})" if isinstance(
        bound, int | float) else f"{loc}: {err['msg']} (got {got!r})"
    for scale, unit_is, word in ((100, "m", "metres"), (1000, "m", "metres"),
                                 (1000, "s", "seconds")):
        if unit == unit_is and isinstance(got, int | float) and got > 0:
            try:
                ExoConfigProbe.check(err["loc"], got / scale)
            except ValueError:
                continue
            return f"{text}; it is in {word}: {got / scale:g}, not {got:g}"
    return text


class ExoConfigProbe:
    """Checks one value against the bounds of the field at ``loc`` (for the hints above)."""

    @staticmethod
    def check(loc, value: float) -> None:
        names = [p for p in loc if isinstance(p, str)]
        parent = _model_at(tuple(names[:-1]))
        field = getattr(parent, "model_fields", {}).get(names[-1]) if parent is not None else None
        if field is None:
            raise ValueError(loc)
        metas = list(field.metadata)
        for arg in getattr(field.annotation, "__args__", ()) or ():  # a tuple's items
            metas += list(getattr(arg, "__metadata__", ())) + [
                m for f in getattr(arg, "__metadata__", ()) for m in getattr(f, "metadata", [])]
        for m in metas:
            for attr, ok in (("gt", value.__gt__), ("ge", value.__ge__), ("lt", value.__lt__),
                             ("le", value.__le__)):
                bound = getattr(m, attr, None)
                if bound is not None and not ok(bound):
                    raise ValueError(loc)


def _suggest(loc) -> str:
    """``; did you mean X?`` for an unknown key close to a field of its section."""
    names = [p for p in loc if isinstance(p, str)]
    parent = _model_at(tuple(names[:-1])) if names else None
    fields = list(getattr(parent, "model_fields", {}))
    close = difflib.get_close_matches(names[-1], fields, n=2, cutoff=0.5) if names else []
    close += [f for f in fields if f not in close and names and any(
        difflib.SequenceMatcher(None, names[-1], part).ratio() >= 0.8 for part in f.split("_"))]
    if not close:
        return f" (the keys of {'.'.join(names[:-1]) or 'the top level'}: {', '.join(fields)})" \
            if 0 < len(fields) <= 12 else ""
    prefix = ".".join(str(p) for p in loc[:-1])
    return "; did you mean " + " or ".join(f"{prefix + '.' if prefix else ''}{c}" for c in close[:3]) + "?"


def _format_error(err: dict[str, Any], tree: dict[str, Any] | None = None) -> str:
    loc = ".".join(str(p) for p in err["loc"] if not str(p).startswith("function-"))
    msg = err["msg"]
    if err["type"] in _BOUND:
        return _range_message(err, loc)
    if err["type"] in ("tuple_type", "list_type") and isinstance(err.get("input"), str | int | float):
        n = _tuple_length(tree or {}, tuple(p for p in err["loc"] if isinstance(p, str)))
        raw = str(err["input"]).strip("()")
        count = f"{n} values, one per joint" if n == 3 else f"{n} values" if n else "values"
        return (f"{loc}: expected a list of {count}, written in brackets: {loc}=[{raw}] "
                f"(got {err['input']!r})")
    if err["type"] == "extra_forbidden":
        return f"{loc}: unknown key{_suggest(err['loc'])}"
    elif err["type"] == "missing":
        msg = "required"
    elif err["type"] == "finite_number":
        msg = "must be a finite number"
    elif err["type"] == "value_error":  # our own validators' words (exo.config.schema)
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


def validate(tree: dict[str, Any], where=None) -> ExoConfig:
    """The tree as an :class:`ExoConfig`, or a :class:`ConfigError` with one line per
    problem; ``where(loc)`` names the file a problem's key is in (None: the command line)."""
    try:
        return ExoConfig.model_validate(tree)
    except ValidationError as exc:
        lines = []
        for e in exc.errors():
            line = _format_error(e, tree)
            file = where(e["loc"]) if where is not None else None
            lines.append(f"{file}: {line}" if file else line)
        raise ConfigError(list(dict.fromkeys(lines))) from None


def _source(path: str | Path, overrides: list[str]):
    """``where(loc)`` for :func:`validate`: None when a ``--set`` override sets the key (or
    a section above or below it), else the last file of the ``extends:`` chain that holds
    it (the config file itself when none does)."""
    keys = [tuple(item.split("=", 1)[0].strip().split(".")) for item in overrides if "=" in item]
    files = config_files(path)

    def where(loc) -> str | None:
        names = tuple(str(p) for p in loc if isinstance(p, str))
        if any(k[:len(names)] == names or names[:len(k)] == k for k in keys):
            return None
        for f in files:  # the file itself first, then what it extends
            try:
                node = yaml.safe_load(f.read_text()) or {}
            except (OSError, yaml.YAMLError):
                continue
            for part in loc:
                node = node.get(part) if isinstance(node, dict) else (
                    node[part] if isinstance(node, list) and isinstance(part, int)
                    and part < len(node) else None)
                if node is None:
                    break
            else:
                return str(f)
        return str(path)

    return where


def load_config(path: str | Path, overrides: list[str] | None = None) -> ExoConfig:
    """Read, override, validate and cross-check a config file; a problem in a file names
    the file, an unknown key the nearest known ones."""
    tree = apply_overrides(read_yaml(path), overrides or [])
    cfg = validate(tree, _source(path, overrides or []))
    check_consistency(cfg)
    return cfg
