"""Progress display: a rich bar on a terminal, a line per 5 % in a log; Ctrl-C handling.

:class:`StageProgress` is the CLI's side of :class:`exo.core.progress.Progress`, the one protocol
every stage reports through: one bar per phase, the stage's figures rendered here."""

from __future__ import annotations

import time

import typer
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from exo_cli.render import console, err_console


class LogProgress:
    """Progress for a log (output not a terminal): one line each time another 5 % is done,
    with the counts, the fields (rate) and the elapsed time and ETA."""

    def __init__(self):
        self.tasks: dict[int, dict] = {}

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def add_task(self, name: str, total: int, completed: int = 0, **fields) -> int:
        tid = len(self.tasks)
        self.tasks[tid] = {"total": max(total, 1), "start": completed, "next": 0.0,
                           "t0": time.perf_counter(), "name": name, **fields}
        return tid

    def update(self, tid: int, completed: int, **fields) -> None:
        t = self.tasks[tid]
        t.update(fields)
        frac = completed / t["total"]
        if frac + 1e-12 < t["next"] and completed < t["total"]:
            return
        t["next"] = (int(frac * 20) + 1) / 20
        dt = time.perf_counter() - t["t0"]
        rate = (completed - t["start"]) / dt if dt > 0 else 0.0
        eta = (t["total"] - completed) / rate if rate > 0 else float("nan")
        info = " ".join(str(v) for k, v in fields.items() if v)
        console.print(f"{t['name']}: {100 * frac:3.0f} % ({completed:,}/{t['total']:,}) {info} "
                      f"elapsed {clock(dt)}, ETA {clock(eta)}", highlight=False, soft_wrap=True)


def clock(s: float) -> str:
    if s != s:  # nan
        return "?"
    return f"{int(s // 60)}:{int(s % 60):02d}"


def progress(*fields: str):
    """A rich progress bar on a terminal, :class:`LogProgress` lines otherwise, each task
    named by its description; ``fields``: task fields shown after the counts."""
    if not console.is_terminal:
        return LogProgress()
    columns = [TextColumn(f"{{task.fields[{f}]}}") for f in fields]
    return Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), *columns,
                    TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(), console=console)


def figures_text(figures: dict, rate: float | None) -> str:
    """A stage's figures as the bar shows them (names of :mod:`exo.core.progress`)."""
    parts = []
    if "samples" in figures:
        parts.append(f"{figures['samples']:,} samples" + (f", {rate:,.0f}/s" if rate else ""))
    if "train_mse_pct" in figures:
        parts.append(f"train {figures['train_mse_pct']:.4f} %  val {figures['val_mse_pct']:.4f} %")
    if "epoch_s" in figures:
        parts.append(f"{figures['epoch_s']:.1f} s/epoch")
    return "  ".join(parts)


class StageProgress:
    """:class:`exo.core.progress.Progress` on the terminal (a bar per phase) or in a log (a line
    per 5 %).  ``on_first_start`` runs once, when the stage starts real work (after its
    cache check: a cached artifact never triggers it)."""

    def __init__(self, on_first_start=None):
        self.bar = progress("info")
        self.on_first_start = on_first_start
        self.task: int | None = None
        self.t0 = 0.0
        self.samples0: int | None = None

    def __enter__(self):
        self.bar.__enter__()
        return self

    def __exit__(self, *exc):
        return self.bar.__exit__(*exc)

    def start(self, phase: str, total: int, done: int = 0) -> None:
        if self.on_first_start is not None:
            first, self.on_first_start = self.on_first_start, None
            first()
        self.task = self.bar.add_task(phase, total=total, completed=done, info="")
        self.t0, self.samples0 = time.perf_counter(), None
        if done:
            console.print(f"resuming {phase}: {done} of {total} already done")

    def advance(self, done: int, **figures: float) -> None:
        rate = None
        if "samples" in figures:
            if self.samples0 is None:  # the rate counts from the first finished unit
                self.samples0, self.t0 = int(figures["samples"]), time.perf_counter()
            dt = time.perf_counter() - self.t0
            rate = (figures["samples"] - self.samples0) / dt if dt > 0 else None
        self.bar.update(self.task, completed=done, info=figures_text(figures, rate))

    def note(self, message: str) -> None:
        console.print(message, highlight=False, soft_wrap=True)


def interruptible(bar, what: str, fn):
    """Run ``fn()`` inside the progress display; Ctrl-C says what is kept and exits 130."""
    try:
        with bar:
            return fn()
    except KeyboardInterrupt:
        err_console.print(f"[yellow]interrupted:[/yellow] {what} kept; run the same command "
                          "again to resume")
        raise typer.Exit(130) from None
