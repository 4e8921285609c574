"""Progress display: a rich bar on a terminal, a line per 5 % in a log; Ctrl-C handling."""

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

    def __init__(self, label: str):
        self.label = label
        self.tasks: dict[int, dict] = {}

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def add_task(self, _name: str, total: int, completed: int = 0, **fields) -> int:
        tid = len(self.tasks)
        self.tasks[tid] = {"total": max(total, 1), "start": completed, "next": 0.0,
                           "t0": time.perf_counter(), **fields}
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
        console.print(f"{self.label}: {100 * frac:3.0f} % ({completed:,}/{t['total']:,}) {info} "
                      f"elapsed {clock(dt)}, ETA {clock(eta)}", highlight=False, soft_wrap=True)


def clock(s: float) -> str:
    if s != s:  # nan
        return "?"
    return f"{int(s // 60)}:{int(s % 60):02d}"


def progress(label: str, *fields: str):
    """A rich progress bar on a terminal, :class:`LogProgress` lines otherwise; ``fields``:
    task fields shown after the counts (e.g. ``"rate"``)."""
    if not console.is_terminal:
        return LogProgress(label)
    columns = [TextColumn(f"{{task.fields[{f}]}}") for f in fields]
    return Progress(TextColumn(f"[bold]{label}"), BarColumn(), MofNCompleteColumn(), *columns,
                    TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(), console=console)


def interruptible(bar, what: str, fn):
    """Run ``fn()`` inside the progress display; Ctrl-C says what is kept and exits 130."""
    try:
        with bar:
            return fn()
    except KeyboardInterrupt:
        err_console.print(f"[yellow]interrupted:[/yellow] {what} kept; run the same command "
                          "again to resume")
        raise typer.Exit(130) from None
