"""The ``exo`` command line: the typer app and its entry point (``exo = exo_cli.cli:main_exit``).

The CLI is the only part that talks to the terminal: the commands are
:mod:`exo_cli.commands`, what they print :mod:`exo_cli.render`, progress
:mod:`exo_cli.progress`, input errors :mod:`exo_cli.errors`, the shared options
:mod:`exo_cli.options`.
"""

from __future__ import annotations

import sys
import warnings
from typing import Annotated

import typer

from exo import __version__
from exo.pipeline.stage_graph import STAGES
from exo_cli.commands import COMMANDS
from exo_cli.motion import motion_app
from exo_cli.render import console, err_console, error, warn
from exo_cli.serve_commands import SERVE_EXAMPLES
from exo_cli.store import store_app


def _hide_help_type() -> None:
    """``-h, --help`` is a flag: typer shows its type as ``<bool>``, which reads like a value
    to give; show nothing there (as for every other flag here)."""
    option = getattr(getattr(typer, "core", None), "TyperOption", None)
    shown = getattr(option, "display_type_rich", None)
    if shown is None:
        return

    def display_type_rich(self, ctx):
        return None if self.name == "help" else shown(self, ctx)

    option.display_type_rich = display_type_rich


_hide_help_type()


def _help_width() -> None:
    """``-h`` in a pipe or a log without ``COLUMNS``: :data:`exo_cli.render.HELP_WIDTH`
    columns instead of rich's 80, which cut option names and defaults with "…"."""
    from exo_cli.render import HELP_WIDTH, output_width

    try:
        from typer import rich_utils
    except ImportError:  # a typer without rich
        return
    width = output_width(wide=HELP_WIDTH)
    if width is not None and getattr(rich_utils, "MAX_WIDTH", 0) is None:
        rich_utils.MAX_WIDTH = width


_help_width()


def one_paragraph(text: str | None) -> str | None:
    """A docstring as one paragraph per blank-line block (the help keeps a docstring's line
    breaks, which cut a command's line in ``exo -h`` mid-sentence)."""
    if not text:
        return text
    return "\n\n".join(" ".join(p.split()) for p in text.strip().split("\n\n"))

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  context_settings={"help_option_names": ["-h", "--help"]},
                  help="Hybrid NMPC-DNN-PI exoskeleton toolkit (squats). The pipeline: "
                       "gen-data → train → evaluate → report; `make reproduce` runs it on "
                       "configs/paper.yaml, `make population` adds dagger after train on "
                       "configs/population.yaml. The learned controllers (nmpc-dnn, hybrid) "
                       "need a trained model: the config's (exo gen-data, exo train) or "
                       "--model FOLDER. Artifacts go to $EXO_ARTIFACTS (default ./artifacts; "
                       "exo store ls, gc, pin).")


def _version(value: bool) -> None:
    if value:
        console.print(f"exo {__version__}")
        raise typer.Exit()


@app.callback()
def main_options(
    version: Annotated[bool, typer.Option("--version", metavar="", callback=_version, is_eager=True,
                                          help="Print the version and exit.")] = False,
) -> None:
    """Hybrid NMPC-DNN-PI exoskeleton toolkit (squats)."""


EXAMPLES = {spec.command: spec.example for spec in STAGES.values() if spec.command in COMMANDS}
"""Each command's example line: a stage's own (:data:`exo.pipeline.stage_graph.STAGES`), and those of
the commands that build no artifact."""
EXAMPLES["bench"] = "exo bench --config configs/paper.yaml"
EXAMPLES.update(SERVE_EXAMPLES)
for _name, _fn in COMMANDS.items():
    example = EXAMPLES.get(_name)
    app.command(_name, help=one_paragraph(_fn.__doc__),
                epilog=f"Example: {example}" if example else None)(_fn)
for _sub in (store_app, motion_app):
    for _info in _sub.registered_commands:
        _info.help = one_paragraph(_info.help or (_info.callback.__doc__ if _info.callback else None))
app.add_typer(store_app, name="store")
app.add_typer(motion_app, name="motion")


def _click_exceptions():
    """click's exception module as typer uses it (typer ≥ 0.25 vendors its own click)."""
    try:
        from typer._click import exceptions
    except ImportError:  # an older typer on plain click
        from click import exceptions
    return exceptions


def _show_warning(message, category, filename, lineno, file=None, line=None):
    """Warnings the library raises for the user (a rebuilt library) as one ``warning:`` line;
    any other warning as Python shows it."""
    if getattr(category, "for_the_user", False):
        warn([str(message)])
    else:
        _python_show_warning(message, category, filename, lineno, file, line)


_python_show_warning = warnings.showwarning


def main(argv: list[str] | None = None) -> int:
    """The ``exo`` entry point: the typer app, with click's usage errors (an unknown option
    or command, a missing value) turned into one ``error:`` line and exit code 2 like every
    other input error."""
    ce = _click_exceptions()
    warnings.showwarning = _show_warning
    try:
        # without standalone mode click returns a command's typer.Exit code instead of exiting
        rv = app(args=argv, prog_name="exo", standalone_mode=False)
    except getattr(ce, "NoArgsIsHelpError", ()):  # `exo` alone: the help was shown
        return 0
    except ce.UsageError as exc:
        ctx = getattr(exc, "ctx", None)
        path = ctx.command_path if ctx is not None else "exo"  # `exo simulate`: its own -h
        error(f"{exc.format_message().rstrip('.')}; see `{path} -h`")
        return 2
    except ce.ClickException as exc:
        error(exc.format_message())
        return exc.exit_code
    except typer.Exit as exc:
        return exc.exit_code
    except typer.Abort:
        err_console.print("[yellow]interrupted[/yellow]")
        return 130
    return rv if isinstance(rv, int) else 0


def main_exit() -> None:  # the console script
    sys.exit(main())
