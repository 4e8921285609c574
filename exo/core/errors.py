"""Errors a user can fix: the CLI prints their message (one line each) and exits non-zero.

The library words its messages in its own terms: an argument by its parameter name
(``workers``), a next step as a :class:`Hint` naming a pipeline command.  A front end
renders both its own way: the CLI shows its option (``--workers``) and the command line to
run, with the user's own ``--config`` and ``--set`` options.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Hint:
    """The next step that fixes an error: run pipeline command ``command`` (with ``force``:
    rebuild its artifact even if cached), or give argument ``instead`` another value."""

    command: str
    """A pipeline command, as the CLI names it: ``"gen-data"``, ``"train"``, ..."""
    force: bool = False
    """Rebuild the command's artifact even if a cached one matches (``--force``)."""
    instead: str | None = None
    """A library argument that, given another value, avoids the command (``"model"``)."""
    args: tuple[str, ...] = ()
    """Options of the command beyond the user's own ``--config``/``--set`` (``("--only",
    "unseen")``, ``("--model", FOLDER)``): the missing piece is the one they make."""
    value: str | None = None
    """The value ``instead`` may take to avoid the command (a model folder found elsewhere)."""

    def __str__(self) -> str:
        """The library's wording, with no command line in it."""
        text = f"rerun the {self.command} stage with force" if self.force else \
            f"run the {self.command} stage first"
        if self.instead and self.value:
            return f"{text} or pass {self.instead} {self.value}"
        return f"{text} or pass another {self.instead}" if self.instead else text


class ExoError(Exception):
    """Base class of errors caused by input (config, files, options), not by a bug.

    ``argument``: the library parameter the message is about; the message then starts with
    that name (``"workers: must be at least 1"``), which a front end may show as its own
    name for it (the CLI's ``--workers``).  ``hint``: the step that fixes it.
    """

    def __init__(self, message: str, *, hint: Hint | None = None, argument: str | None = None):
        if argument is not None and not message.startswith(argument):
            raise ValueError(f"message {message!r} does not start with its argument {argument!r}")
        self.message = message
        self.hint = hint
        self.argument = argument
        super().__init__(message if hint is None else f"{message}; {hint}")

    def problem_lines(self) -> list[str]:
        """The problems, one line each, without the hint."""
        return [self.message]

    def lines(self) -> list[str]:
        """The problems, one line each, in the library's wording, the hint after the last."""
        out = self.problem_lines()
        if self.hint is not None:
            out[-1] = f"{out[-1]}; {self.hint}"
        return out


class ConfigError(ExoError):
    """A config file or override is invalid; one message line per problem."""

    def __init__(self, problems: list[str], *, argument: str | None = None):
        self.problems = problems
        super().__init__("; ".join(problems), argument=argument)
        if argument is not None and not all(p.startswith(argument) for p in problems):
            raise ValueError(f"every problem must start with its argument {argument!r}")

    def problem_lines(self) -> list[str]:
        return list(self.problems)
