"""Input errors as the user meets them: one red line each, exit code 2, no traceback.

The library's errors name arguments and next steps in its own terms (:mod:`exo.core.errors`);
here they get the CLI's words: an argument becomes its option (``workers`` → ``--workers``)
and a :class:`~exo.core.errors.Hint` the command line to run, with the user's own ``--config``
and ``--set`` options.
"""

from __future__ import annotations

import functools
import shlex
from pathlib import Path

import typer

from exo.core.errors import ExoError, Hint
from exo_cli.options import OPTION_OF
from exo_cli.render import err_console, error


def option_of(argument: str) -> str:
    return OPTION_OF.get(argument, "--" + argument.replace("_", "-"))


def user_options(config: Path | str, overrides: list[str]) -> list[str]:
    """``--config FILE`` and each ``--set KEY=VALUE`` of this command line."""
    out = ["--config", str(config)]
    for item in overrides:
        out += ["--set", item]
    return out


def command_line(hint: Hint, config: Path | str, overrides: list[str]) -> str:
    """The hint's command with the user's own config and overrides, ready to paste."""
    parts = ["exo", *hint.command.split(), *user_options(config, overrides), *hint.args]
    if hint.force:
        parts.append("--force")
    return shlex.join(parts)


def hint_text(hint: Hint, config: Path | str, overrides: list[str]) -> str:
    cmd = command_line(hint, config, overrides)
    text = f"rebuild it with `{cmd}`" if hint.force else f"run `{cmd}` first"
    if hint.instead and hint.value:
        return f"{text} or pass {option_of(hint.instead)} {shlex.quote(hint.value)}"
    return f"{text} or pass another {option_of(hint.instead)}" if hint.instead else text


def error_lines(exc: ExoError, config: Path | str, overrides: list[str]) -> list[str]:
    """The error's lines in the CLI's words."""
    lines = exc.problem_lines()
    if exc.argument is not None:
        n = len(exc.argument)
        lines = [option_of(exc.argument) + line[n:] for line in lines]
    if exc.hint is not None:
        lines[-1] = f"{lines[-1]}; {hint_text(exc.hint, config, overrides)}"
    return lines


def user_errors(fn):
    """Turn input errors into one red line each on stderr and exit code 2, no traceback."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except ExoError as exc:
            for line in error_lines(exc, kwargs["config"], kwargs.get("set_") or []):
                error(line)
            raise typer.Exit(2) from None
        except KeyboardInterrupt:
            err_console.print("[yellow]interrupted[/yellow]")
            raise typer.Exit(130) from None

    return wrapper
