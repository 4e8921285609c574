"""Checks that keep the README and docs/ true against the code (used by test_docs.py):
every ``exo …`` command line parses with the real CLI (the parser only: nothing runs),
every option a usage line names exists, every config key named is in the schema, every
relative link and every repository file named exists."""

from __future__ import annotations

import contextlib
import io
import re
import shlex
import typing
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
FILE_EXT = (".h5", ".json", ".yaml", ".yml", ".md", ".py", ".c", ".h", ".png", ".npz", ".pt",
            ".onnx", ".html", ".sto", ".mot", ".csv", ".txt", ".toml", ".so", ".lock")
REPO_DIRS = ("configs/", "docs/", "exo/", "exo_cli/", "stages/", "tests/", ".ci/")


def _click_app():
    import typer

    from exo_cli.cli import app

    return typer.main.get_command(app)


def command_lines(text: str) -> list[str]:
    """``exo …`` command lines: in code blocks (continuations joined, comments dropped)
    and in inline code."""
    out: list[str] = []
    in_block = False
    pending = ""
    for line in text.splitlines():
        if line.strip().startswith("```"):
            in_block = not in_block
            continue
        if in_block:
            line = pending + line.strip()
            pending = ""
            if line.endswith("\\"):
                pending = line[:-1] + " "
                continue
            code = line.split(" #", 1)[0].strip()
            code = re.sub(r"^\$ ", "", code)
            if code.startswith("exo "):
                out.append(code)
        else:
            out += [m for m in re.findall(r"`(exo [^`]+)`", line)]
    return out


def check_command(line: str) -> str | None:
    """None when ``line`` parses; else why not.  A usage line (with ``[...]``
    placeholders) is checked for its options only."""
    group = _click_app()
    if "→" in line:  # a diagram, not a command line
        return None
    try:
        args = shlex.split(line)[1:]
    except ValueError as exc:
        return f"{line}: {exc}"
    if not args or args[0] in ("-h", "--help", "--version") or args[0].isupper():
        return None  # exo's own options, or a placeholder (``exo COMMAND -h``)
    sub = group.get_command(None, args[0])
    if sub is None:
        return f"{line}: no command {args[0]!r}"
    rest = args[1:]
    subs = [sub]
    if hasattr(sub, "get_command"):  # a group: exo store ...
        names = [a for a in rest if not a.startswith("-") and a not in ("|", "[", "]")]
        if not names:
            return None
        if "|" in rest:  # a synopsis of several subcommands: exo store ls | verify | gc
            subs = [sub.get_command(None, n) for n in names if sub.get_command(None, n)]
        else:
            inner = sub.get_command(None, rest[0])
            if inner is None:
                return f"{line}: no command {args[0]} {rest[0]!r}"
            subs, rest = [inner], rest[1:]
    if any("[" in a or "|" in a or a in ("...", "…") or a.isupper() for a in rest) or "<" in line:
        known = {o for c in subs for p in c.params for o in (*p.opts, *p.secondary_opts)}
        flags = {f.split("=")[0] for f in re.findall(r"--[a-z][a-z0-9-]*", line)}
        bad = sorted(f for f in flags if f not in known)
        return f"{line}: unknown options {', '.join(bad)}" if bad else None
    try:
        with contextlib.redirect_stdout(io.StringIO()):  # --help prints before it exits
            subs[0].make_context(args[0], list(rest), parent=None)
    except Exception as exc:  # click's usage errors, whatever click typer vendors
        if type(exc).__name__ == "Exit" and getattr(exc, "exit_code", 0) == 0:
            return None  # --help
        return f"{line}: {type(exc).__name__}: {exc}"
    return None


def _fields(model) -> dict:
    return getattr(model, "model_fields", {})


def _submodel(annotation):
    """The pydantic model inside an annotation (X, X | None, list[X], Annotated[...])."""
    if hasattr(annotation, "model_fields"):
        return annotation
    for arg in typing.get_args(annotation):
        found = _submodel(arg)
        if found is not None:
            return found
    return None


def key_exists(key: str) -> bool:
    from exo.config.schema import ExoConfig

    model = ExoConfig
    for part in key.split("."):
        fields = _fields(model)
        if part not in fields:
            return False
        model = _submodel(fields[part].annotation)
        if model is None:
            return part == key.split(".")[-1]
    return True


def config_keys(text: str) -> list[str]:
    """Dotted config keys named in inline code or in ``--set KEY=VALUE``."""
    from exo.config.schema import ExoConfig

    sections = set(_fields(ExoConfig))
    found = []
    tokens = re.findall(r"`([^`\s]+)`", text) + re.findall(r"--set[ =]'?([^\s'`]+)", text)
    for tok in tokens:
        tok = tok.split("=", 1)[0].rstrip(".,:;)")
        if tok.endswith(FILE_EXT) or "/" in tok or not re.fullmatch(r"[a-z_]+(\.[a-z_0-9]+)+", tok):
            continue
        if tok.split(".")[0] in sections:
            found.append(tok)
    return found


def links_and_files(doc: Path, text: str) -> list[str]:
    """Relative links and repository files named that do not exist."""
    missing = []
    for target in re.findall(r"\]\(([^)\s]+)\)", text):
        if re.match(r"[a-z]+:", target) or target.startswith("#"):
            continue
        path = (doc.parent / target.split("#")[0]).resolve()
        if not path.exists():
            missing.append(f"link {target}")
    for tok in re.findall(r"`([^`\s]+)`", text):
        tok = tok.rstrip(".,:;)")
        if tok.startswith(REPO_DIRS) and not any(c in tok for c in "<>*{}$"):
            if not (REPO / tok).exists():
                missing.append(f"file {tok}")
    return missing


def problems(doc: Path, text: str | None = None) -> list[str]:
    """Everything wrong with one document."""
    text = doc.read_text() if text is None else text
    out = [p for line in command_lines(text) if (p := check_command(line))]
    out += [f"unknown config key {k}" for k in config_keys(text) if not key_exists(k)]
    out += links_and_files(doc, text)
    return [f"{doc.name}: {p}" for p in out]
