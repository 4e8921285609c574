"""The served controller on this machine: ``exo_server.c`` (:mod:`exo.export.server_c`) compiled
with the exported ``exo_hybrid.c`` by the project's compiler, run as a subprocess on
loopback (``exo serve``, ``exo hil``, ``exo bench --only serve``).

A :class:`ServerProcess` starts the program, reads its ``ready`` line (the port it bound:
``port=0`` asks for a free one), and can be killed and restarted on the same port (the
fault of a controller process dying).  Stopping it sends SIGTERM and reads the counters it
prints on the way out.
"""

from __future__ import annotations

import json
import os
import selectors
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from exo.core.errors import ExoError
from exo.export.c_export import render
from exo.export.server_c import render_server
from exo.export.wire import LOOPBACK
from exo.native.cbuild import find_compiler

CFLAGS = ["-O2", "-std=c99", "-Wall", "-Wextra", "-Werror"]
"""The server builds warning-free, strictly C99 (with POSIX sockets), with these."""

READY_TIMEOUT_S = 10.0


def write_sources(folder: Path, policy, meta: dict, cfg, model_hash: str,
                  precision: str = "float64") -> Path:
    """``exo_hybrid.h``, ``exo_hybrid.c`` and ``exo_server.c`` of ``policy`` into ``folder``
    (the texts ``exo export --with-server`` writes; here for a network not in the store,
    e.g. the bench's)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    header, source, _ = render(policy, meta, cfg, model_hash, precision)
    (folder / "exo_hybrid.h").write_text(header)
    (folder / "exo_hybrid.c").write_text(source)
    (folder / "exo_server.c").write_text(render_server(policy, meta, cfg, model_hash, precision))
    return folder


def build_server(export: Path, out: Path) -> Path:
    """Compile ``export``'s ``exo_server.c`` and ``exo_hybrid.c`` into the program ``out``."""
    export = Path(export)
    if not (export / "exo_server.c").is_file():
        raise ExoError(f"{export}: no exo_server.c (export with --with-server)")
    cc = find_compiler()
    if cc is None:
        raise ExoError("serve: no C compiler found (set CC or install gcc)")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    cmd = [cc, *CFLAGS, f"-I{export}", "-o", str(out), str(export / "exo_server.c"),
           str(export / "exo_hybrid.c"), "-lm"]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    if p.returncode != 0:
        raise ExoError(f"{export / 'exo_server.c'}: does not compile: {p.stderr.strip()[:400]}")
    return out


@dataclass
class ServerOptions:
    """The server's command-line flags (docs/deploy.md)."""

    rate_hz: float | None = None  # None: the export's control rate
    watchdog_periods: int | None = None
    ramp_periods: int | None = None
    guard: bool | None = None
    max_seconds: float = 3600.0

    def args(self) -> list[str]:
        out = ["--max-seconds", f"{self.max_seconds:g}"]
        if self.rate_hz is not None:
            out += ["--rate-hz", repr(float(self.rate_hz))]
        if self.watchdog_periods is not None:
            out += ["--watchdog-periods", str(int(self.watchdog_periods))]
        if self.ramp_periods is not None:
            out += ["--ramp-periods", str(int(self.ramp_periods))]
        if self.guard is not None:
            out += ["--guard", "on" if self.guard else "off"]
        return out


@dataclass
class ServerProcess:
    """The compiled server, running (a context manager: stopped on exit)."""

    exe: Path
    options: ServerOptions = field(default_factory=ServerOptions)
    port: int = 0
    proc: subprocess.Popen | None = None
    ready: dict = field(default_factory=dict)
    exits: list[dict] = field(default_factory=list)
    """What each stopped process printed last (its counters), or how it ended."""
    starts: int = 0

    def start(self, wait: bool = True) -> ServerProcess:
        """Start it on :attr:`port` (0: a free port, read back); ``wait``: until ready."""
        cmd = [str(self.exe), "--host", LOOPBACK, "--port", str(self.port), *self.options.args()]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True, bufsize=1)
        self.starts += 1
        if wait:
            self.wait_ready()
        return self

    def wait_ready(self, timeout: float = READY_TIMEOUT_S) -> dict:
        p = self.proc
        sel = selectors.DefaultSelector()
        sel.register(p.stdout, selectors.EVENT_READ)
        end = time.monotonic() + timeout
        line = ""
        try:
            while time.monotonic() < end and not line:
                if not sel.select(max(0.0, end - time.monotonic())):
                    break
                line = p.stdout.readline()
                if not line:  # it exited
                    break
        finally:
            sel.close()
        if not line.startswith("exo_server ready"):
            err = p.stderr.read() if p.poll() is not None else ""
            self.kill()
            raise ExoError(f"{self.exe}: did not start ({(err or line or 'no ready line').strip()[:300]})")
        self.ready = dict(kv.split("=", 1) for kv in line.split()[2:])
        self.port = int(self.ready["port"])
        return self.ready

    def kill(self) -> None:
        """SIGKILL (the fault: the process dies, nothing printed)."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=5)
            self.exits.append({"killed": True})
        self._close()

    def stop(self) -> dict:
        """SIGTERM and its counters (the JSON line it prints on the way out)."""
        p = self.proc
        if p is None:
            return {}
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
        try:  # running, or ended by itself (--max-seconds): its last lines either way
            text, err = p.communicate(timeout=5)
        except subprocess.TimeoutExpired:
            p.kill()
            text, err = p.communicate(timeout=5)
        lines = [x for x in (text or "").splitlines() if x.startswith("{")]
        out = json.loads(lines[-1]) if lines else {}
        out["stderr"] = (err or "").strip().splitlines()
        self.exits.append(out)
        self._close()
        return out

    def _close(self) -> None:
        if self.proc is not None:
            for f in (self.proc.stdout, self.proc.stderr):
                if f is not None:
                    f.close()
        self.proc = None

    def __enter__(self) -> ServerProcess:
        return self if self.proc is not None else self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def busy_loop(seconds: float) -> subprocess.Popen:
    """A competing CPU load: one process spinning on one core for ``seconds`` (at most)."""
    code = (f"import time\nend = time.perf_counter() + {float(seconds)!r}\n"
            "while time.perf_counter() < end:\n    pass\n")
    return subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, env={**os.environ})
