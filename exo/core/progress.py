"""One progress protocol for every long stage: phases of counted work, figures, notes.

A stage reports through a :class:`Progress` and prints nothing; the CLI renders it (a rich
bar on a terminal, log lines otherwise).  Every stage speaks the same three calls::

    progress.start("rollouts", total=48, done=12)   # a phase begins (12 resumed)
    progress.advance(13, samples=9_750)              # units finished, with figures
    progress.note("rebuilt the damaged …")           # something the user should know

Figures are plain numbers under stable names (``samples``, ``train_mse_pct``,
``val_mse_pct``, ``epoch_s``), so the renderer, not the stage, decides how they look.  A
callback may raise ``KeyboardInterrupt`` to stop the stage as Ctrl-C would (the tests do).
"""

from __future__ import annotations

from typing import Protocol


class Progress(Protocol):
    """What a stage tells the user while it works."""

    def start(self, phase: str, total: int, done: int = 0) -> None:
        """A phase of ``total`` units begins, ``done`` of them already finished."""

    def advance(self, done: int, **figures: float) -> None:
        """``done`` units of the current phase are finished."""

    def note(self, message: str) -> None:
        """A one-line message for the user."""


class Silent:
    """The progress of a stage run without a user watching (library calls, tests)."""

    def start(self, phase: str, total: int, done: int = 0) -> None:
        pass

    def advance(self, done: int, **figures: float) -> None:
        pass

    def note(self, message: str) -> None:
        pass


class Prefixed:
    """Another :class:`Progress` whose phases are named within a larger step (a DAgger
    round's rollouts, training and population: ``round 2: rollouts``)."""

    def __init__(self, inner: Progress, prefix: str):
        self.inner, self.prefix = inner, prefix

    def start(self, phase: str, total: int, done: int = 0) -> None:
        self.inner.start(f"{self.prefix}{phase}", total, done)

    def advance(self, done: int, **figures: float) -> None:
        self.inner.advance(done, **figures)

    def note(self, message: str) -> None:
        self.inner.note(message)


SILENT = Silent()
