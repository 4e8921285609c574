"""``exo store``: look after the artifacts root as a whole (ls, verify, gc, du).

The work is :mod:`exo.pipeline.store`'s (silent, it returns data); this module parses the options
and prints.  docs/store.md describes the sub-commands and the store's layout.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from exo.core.artifacts import artifacts_root
from exo_cli.errors import user_errors
from exo_cli.render import console, warn

store_app = typer.Typer(
    no_args_is_help=True, context_settings={"help_option_names": ["-h", "--help"]},
    help="The artifacts store as a whole: list it, verify it, remove what no config reaches "
         "(gc; pin keeps an artifact and what it was made from), its size per stage. Only the "
         "stage folders are read or removed (never kernels/, policies/, test-cache/).")

RootOpt = Annotated[Path | None, typer.Option(
    "--root", metavar="DIR", help="Artifacts root (default: $EXO_ARTIFACTS or ./artifacts).")]
ConfigsOpt = Annotated[list[Path] | None, typer.Option(
    "--config", "-c", metavar="FILE",
    help="A config whose artifacts are reached, i.e. kept (repeatable; default: every "
         "configs/*.yaml of the repository this runs in).")]

def human(n: int) -> str:
    """Bytes as B, kB, MB, GB (powers of 1000, as the rest of exo words sizes)."""
    for unit, scale in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= scale:
            return f"{n / scale:,.1f} {unit}"
    return f"{n} B"


def _short(upstream: dict) -> str:
    """``name:hash8`` per upstream input (lists and ``+``-joined hashes shortened each)."""
    out = []
    for name, value in upstream.items():
        parts = value if isinstance(value, list) else str(value).split("+")
        out.append(f"{name}:{'+'.join(str(p)[:8] for p in parts)}")
    return " ".join(out) or "—"


def _reach_word(e) -> str:
    from exo.pipeline.reach import NO_RULE
    from exo.pipeline.store import PINNED

    if PINNED in e.reached_by:
        return "pinned" + (", reached" if set(e.reached_by) - {PINNED, NO_RULE} else "")
    if e.reached_by == [NO_RULE]:
        return "kept (no rule)"
    return "reached" if e.reached else "unreached"


def _root(root: Path | None) -> Path:
    from exo.pipeline.store import open_root

    return open_root(root if root is not None else artifacts_root())


def _configs(config: list[Path] | None) -> list[Path]:
    from exo.pipeline.store import default_configs

    return list(config) if config else default_configs()


@store_app.command("ls", epilog="Example: exo store ls --config configs/smoke.yaml")
@user_errors
def ls(config: ConfigsOpt = None, root: RootOpt = None) -> None:
    """List every artifact and work folder: stage, key, config, created, size, upstream, reached."""
    from exo.pipeline.reach import listing
    from exo.pipeline.store import ARTIFACT, TEMPORARY

    folder = _root(root)
    entries = listing(folder, _configs(config))
    rows = [[e.stage, e.key if e.kind == ARTIFACT else e.path.name, e.kind,
             e.config_name or "—", e.created.replace("T", " ")[:19], human(e.size),
             _short(e.upstream) if e.kind == ARTIFACT else "—",
             "—" if e.kind == TEMPORARY else _reach_word(e)]
            for e in entries]
    console.print(f"{folder}: {len(entries)} folders, {human(sum(e.size for e in entries))}",
                  highlight=False, soft_wrap=True)
    head = ["stage", "key", "kind", "config", "created", "size", "upstream", "reached"]
    console.print(columns(head, rows, right={5}), markup=False, highlight=False,
                  soft_wrap=True, emoji=False)


def columns(head: list[str], rows: list[list[str]], right: set[int] = frozenset()) -> str:
    """Plain aligned columns, one line per row: a rich table takes 0.5 s per 1,000 rows,
    and plain lines are what grep and scripts want from a listing."""
    widths = [max(len(r[j]) for r in [head, *rows]) for j in range(len(head))]
    return "\n".join("  ".join(x.rjust(w) if j in right else x.ljust(w)
                               for j, (x, w) in enumerate(zip(r, widths, strict=True))).rstrip()
                     for r in [head, *rows])


@store_app.command("verify", epilog="Example: exo store verify")
def verify(root: RootOpt = None) -> None:
    """Check every artifact's files against its manifest; exit code 1 if any is damaged."""
    _verify(root=root, config=None)


@user_errors
def _verify(*, root: Path | None, config: None) -> None:
    from exo.pipeline.store import verify_store

    result = verify_store(_root(root))
    for d in result.damaged:
        console.print(f"[red]damaged:[/red] {d.entry.path}: {'; '.join(d.problems)}",
                      highlight=False, soft_wrap=True)
    bad = len(result.damaged)
    console.print(f"{result.checked} artifacts checked: "
                  f"{f'{bad} damaged' if bad else 'all intact'}", highlight=False)
    if bad:
        raise typer.Exit(1)


@store_app.command("gc", epilog="Example: exo store gc --config configs/paper.yaml --dry-run")
@user_errors
def gc(
    config: ConfigsOpt = None,
    dry_run: Annotated[bool, typer.Option(
        "--dry-run", metavar="", help="Only list what would go and the space it would free.")] = False,
    root: RootOpt = None,
) -> None:
    """Remove every folder no config reaches (a locked one is kept); --dry-run only lists."""
    from exo.pipeline.reach import collect

    result = collect(_root(root), _configs(config), dry_run=dry_run)
    verb = "would remove" if dry_run else "removed"
    for e in result.removed:
        console.print(f"{verb} {e.path} ({e.kind}, {human(e.size)})", highlight=False,
                      soft_wrap=True)
    for path in result.locks:
        console.print(f"{verb} {path} (stale lock file)", highlight=False, soft_wrap=True)
    keep = "would keep" if dry_run else "kept"
    warn([f"{keep} {e.path} ({e.kind}): another process holds its lock {e.lock} (it is being "
          "built); run gc again when it is done" for e in result.locked])
    n = len(result.removed)
    what = f"{n} folder{'s' * (n != 1)}, {len(result.locks)} lock file{'s' * (len(result.locks) != 1)}"
    if not n and not result.locks:
        console.print("nothing to remove: every folder is reached by a config"
                      + (" or locked" if result.locked else ""), highlight=False)
    else:
        console.print(f"{'would free' if dry_run else 'freed'} {human(result.freed)} ({what})",
                      highlight=False)


ArtifactsArg = Annotated[list[str] | None, typer.Argument(
    metavar="ARTIFACT...", help=("An artifact: the folder a command printed after `artifacts:`, "
                                 "STAGE/KEY or a key (a unique prefix of 6 characters or more)."),
    show_default=False)]


@store_app.command("pin", epilog="Example: exo store pin artifacts/simulate/2bb1883608a77bdc")
def pin(artifacts: ArtifactsArg = None, root: RootOpt = None) -> None:
    """Keep artifacts through every gc, with everything they were made from (their model,
    its dataset, ...); with no ARTIFACT, list the pins. Recorded in pins.json at the root."""
    _pin(artifacts=artifacts, root=root, config=None)


@store_app.command("keep", epilog="Example: exo store keep simulate/2bb1883608a77bdc")
def keep(artifacts: ArtifactsArg = None, root: RootOpt = None) -> None:
    """The same as pin: keep artifacts (and what they were made from) through every gc."""
    _pin(artifacts=artifacts, root=root, config=None)


@user_errors
def _pin(*, artifacts: list[str] | None, root: Path | None, config: None) -> None:
    from exo.pipeline.store import PINNED, pin, read_pins, scan, upstream_closure

    folder = _root(root)
    if artifacts:
        for e in pin(folder, artifacts):
            console.print(f"pinned {e.path} ({e.stage}, {human(e.size)})", highlight=False,
                          soft_wrap=True)
    pins = read_pins(folder)
    if not pins:
        console.print(f"no pins in {folder}", highlight=False)
        return
    entries = scan(folder)
    kept = upstream_closure(entries, [e for e in entries if f"{e.stage}/{e.key}" in pins
                                      and e.kind == "artifact"])
    console.print(f"{len(pins)} pin{'s' * (len(pins) != 1)}: {', '.join(pins)}; gc keeps "
                  f"{len(kept)} artifact{'s' * (len(kept) != 1)} ({human(sum(e.size for e in kept))}) "
                  f"as {PINNED}", highlight=False, soft_wrap=True)


@store_app.command("unpin", epilog="Example: exo store unpin simulate/2bb1883608a77bdc")
def unpin(artifacts: Annotated[list[str], typer.Argument(
        metavar="ARTIFACT...", help="A pinned artifact (as for pin).")], root: RootOpt = None) -> None:
    """Let gc remove artifacts again when no config reaches them."""
    _unpin(artifacts=artifacts, root=root, config=None)


@user_errors
def _unpin(*, artifacts: list[str], root: Path | None, config: None) -> None:
    from exo.pipeline.store import unpin as unpin_

    for name in unpin_(_root(root), artifacts):
        console.print(f"unpinned {name}", highlight=False)


@store_app.command("du", epilog="Example: exo store du")
def du(root: RootOpt = None) -> None:
    """Print the bytes on disk per stage and in all (kernels/ and policies/ not counted)."""
    _du(root=root, config=None)


@user_errors
def _du(*, root: Path | None, config: None) -> None:
    from exo.pipeline.store import disk_usage

    folder = _root(root)
    sizes = disk_usage(folder)
    t = Table(title=f"{folder}: bytes on disk per stage", title_justify="left")
    for col, justify in (("stage", "left"), ("size", "right"), ("bytes", "right")):
        t.add_column(col, justify=justify, no_wrap=True)
    for stage, n in sizes.items():
        t.add_row(stage, human(n), str(n))
    total = sum(sizes.values())
    t.add_row("total", human(total), str(total), style="bold")
    console.print(t)  # a pipe: unbounded (exo_cli.render.output_width)
