"""Building and loading the project's C libraries: the compiler, the cache's trust, the
build, its publication and its loading — what the loop's kernels (:mod:`exo.nmpc.kernels`) and
the learned controllers' library (:mod:`exo.net.policy`) share.

:func:`compile_functions` generates C for CasADi functions with CasADi's
``CodeGenerator``, adds hand-written sources and builds one shared library, for this
machine's vector instructions when the compiler takes ``-march=native``
(:data:`NATIVE_FLAGS`).  The library is cached under ``<artifacts>/<subdir>/<hash>/`` where the
hash covers the generated source, the hand-written one, the compiler command and target and
CasADi's version.  The build writes into a temporary folder that is renamed into place, so a
crash leaves no half library that looks finished.

A library from the cache runs as this process's own code, so it is loaded only when it can
be trusted (:func:`load_library`): its folder and every folder above it up to the
artifacts root must be writable by no one else (group and others may not write, the owner
is this user or root; an :class:`UnsafeFolder` error names the folder otherwise), and the
library must match the build record written next to it when it was built
(``build.json``: its BLAKE2b checksum and size, the compiler command, the sources' hashes).
A library that does not match, or has no record (built by an older version), is never
loaded: it is rebuilt in place, with a :class:`LibraryRebuilt` warning saying why.
"""

from __future__ import annotations

import ctypes
import grp
import hashlib
import json
import os
import pwd
import re
import shutil
import stat
import subprocess
import tempfile
import warnings
from functools import lru_cache
from pathlib import Path

import casadi as ca

from exo.core.artifacts import artifacts_root
from exo.core.errors import ExoError

CSRC = Path(__file__).parent / "csrc"
"""The hand-written C of the loop's library: the NMPC's solver, the learned controllers
and the closed loop that drives them (with the generated functions)."""
CFLAGS = ["-O2", "-fPIC", "-shared", "-std=c99", "-ffp-contract=off"]
"""No FMA contraction and (without -ffast-math) no reassociation: the library computes what
the C says in IEEE double, whatever instructions the target has."""
FAST_FLAGS = ["-O3", "-fPIC", "-shared", "-std=c99", "-ffp-contract=fast"]
"""For the training kernel: the vectoriser's full width and fused multiply-adds (still no
reassociation, so a build computes the same on every run)."""
NATIVE_FLAGS = ("-march=native", "-mno-fma", "-mno-fma4")
"""Added when the compiler takes them (``EXO_NATIVE=0``: never): this machine's vector
instructions, measured 1.5x on the NMPC's residual and Jacobian (docs/loop.md), without
the fused multiply-add instructions, which GCC's vectoriser emits even under
``-ffp-contract=off`` (an ``addsub`` pattern became ``vfmsubadd``: one rounding instead of
two, a last-bit change); a library that holds one all the same (:func:`fused_ops`) is
rebuilt without these flags.  The cache key holds the target the compiler resolved, so
machines of other kinds sharing an artifacts folder each build their own."""


@lru_cache(maxsize=4)
def native_target(cc: str) -> str | None:
    """What ``-march=native`` means to ``cc`` here (every target option gcc resolved,
    else the CPU's flags from /proc/cpuinfo), or None when it is off or the
    compiler refuses the flags (not x86, not gcc or clang)."""
    if os.environ.get("EXO_NATIVE", "1") == "0":
        return None
    try:
        ok = subprocess.run([cc, *NATIVE_FLAGS, "-x", "c", "-c", "-o", os.devnull, "-"],
                            input="int x;\n", capture_output=True, text=True,
                            timeout=30).returncode == 0
        if not ok:
            return None
        q = subprocess.run([cc, *NATIVE_FLAGS, "-Q", "--help=target"], capture_output=True,
                           text=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return None
    # every target option gcc resolved (-march, -mtune and each instruction set on or off:
    # two VMs of one -march may differ in the sets their host lets through)
    lines = [ln.split() for ln in q.stdout.splitlines() if ln.strip().startswith("-m")]
    target = " ".join("".join(parts) for parts in lines if parts)
    if not target:  # not gcc (clang): the CPU's own description
        try:
            info = Path("/proc/cpuinfo").read_text()
            target = next((ln for ln in info.splitlines() if ln.startswith("flags")), "")
        except OSError:
            target = ""
    return "native " + hashlib.sha256(target.encode()).hexdigest()[:16]


_FUSED = re.compile(r"\bv?f(n)?m(add|sub|addsub|subadd)[0-9]*[sp][sd]\b")


def fused_ops(lib: Path) -> int | None:
    """How many fused multiply-add instructions ``objdump -d`` finds in ``lib`` (None:
    no objdump to look with)."""
    tool = shutil.which("objdump")
    if tool is None:
        return None
    proc = subprocess.run([tool, "-d", str(lib)], capture_output=True, text=True)
    if proc.returncode != 0:
        return None
    return len(_FUSED.findall(proc.stdout))


def compile_flags(cc: str, native: bool = True, fast: bool = False) -> tuple[list[str], str]:
    """The flags of a library build and what goes into its cache key besides them."""
    target = native_target(cc) if native else None
    base = FAST_FLAGS if fast else CFLAGS
    if target is None:
        return base, ""
    return [*base, *(NATIVE_FLAGS[:1] if fast else NATIVE_FLAGS)], target
LIBRARY = "libexo.so"
RECORD = "build.json"
"""The build record next to each cached library (see the module doc)."""
_RECORD_FORMAT = 1


def find_compiler() -> str | None:
    cc = os.environ.get("CC") or "cc"
    return shutil.which(cc) or shutil.which("gcc")


class CompilerMissing(ExoError):
    pass


class UnsafeFolder(ExoError):
    """A cached library's folder (or one above it, up to the artifacts root) can be written
    by others, so nothing compiled in it is loaded."""


class LibraryRebuilt(RuntimeWarning):
    """A cached library did not match its build record (or had none) and was rebuilt; a
    front end may show :attr:`path` and :attr:`reason` (the warning's text says both)."""

    for_the_user = True  # the CLI shows it as one ``warning:`` line

    def __init__(self, path: Path, reason: str):
        self.path = path
        self.reason = reason
        super().__init__(f"{path}: {reason}; rebuilt it (the mismatching file was not loaded)")


def _checksum(data: bytes) -> str:
    return hashlib.blake2b(data, digest_size=32).hexdigest()


def _file_problem(path: Path) -> str | None:
    """Why ``path`` (no link followed) is not a file only this user (or root) can write;
    None when it is."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return "missing"
    if not stat.S_ISREG(st.st_mode):
        return "not a regular file"
    if st.st_uid not in (os.getuid(), 0):
        return f"owned by another user (uid {st.st_uid})"
    if st.st_mode & stat.S_IWOTH or (st.st_mode & stat.S_IWGRP and not _private_group(st.st_gid)):
        return f"writable by others (mode {stat.S_IMODE(st.st_mode):04o})"
    return None


def _private_group(gid: int) -> bool:
    """Whether group ``gid`` is this user's own (a user-private group, as umask 002 setups
    have: this user's primary group, with no other member): its write bit lets no one else
    in."""
    if gid != os.getgid():
        return False
    try:
        me = pwd.getpwuid(os.getuid()).pw_name
        members = set(grp.getgrgid(gid).gr_mem) - {me}
        others = [p for p in pwd.getpwall() if p.pw_gid == gid and p.pw_uid != os.getuid()]
    except KeyError:
        return False
    return not members and not others


def _store_folders(folder: Path, store: Path) -> list[Path]:
    """The folders whose writers could change what is loaded from ``folder``: it and each
    folder above it up to the artifacts root ``store``, links resolved, and for a link on
    the way (the test suite links ``kernels/`` to a shared cache) also its target's parent,
    which could swap the target."""
    try:
        rel = folder.relative_to(store)
    except ValueError:  # not under the root as given: judge its real path alone
        return [folder.resolve(), folder.resolve().parent]
    out: list[Path] = []
    steps = [store, *(store / Path(*rel.parts[:i]) for i in range(1, len(rel.parts) + 1))]
    for step in steps:
        real = step.resolve()
        out.append(real)
        if step.is_symlink():
            out.append(real.parent)
    return list(dict.fromkeys(out))


def check_folders(folder: Path, store: Path | None = None) -> None:
    """Raise :class:`UnsafeFolder` (one line, naming the folder and its mode or owner) when
    ``folder`` or a folder above it up to the artifacts root ``store`` is writable by
    group or others or owned by another user than this one or root."""
    me = os.getuid()
    store = Path(os.path.abspath(store or artifacts_root()))
    for f in _store_folders(Path(os.path.abspath(folder)), store):
        try:
            st = os.stat(f)
        except FileNotFoundError:
            continue
        mode = stat.S_IMODE(st.st_mode)
        shared_write = mode & stat.S_IWOTH or (mode & stat.S_IWGRP and not _private_group(st.st_gid))
        if st.st_uid not in (me, 0):
            why = f"is owned by another user (uid {st.st_uid}, mode {mode:04o})"
        elif shared_write and not mode & stat.S_ISVTX:  # sticky (/tmp): no one replaces our entries
            why = f"has mode {mode:04o} (others can write it)"
        else:
            continue
        raise UnsafeFolder(f"{f}: {why}, so compiled libraries are not loaded from it; "
                           f"make it writable by you only (chmod go-w) or set EXO_ARTIFACTS "
                           f"to a folder only you can write")


def library_problem(lib: Path) -> str | None:
    """Why the cached library ``lib`` may not be loaded (it or its build record is missing,
    writable by others or owned by another user, or the library's checksum, size or key
    does not match the record); None when it matches.  The folders are
    :func:`check_folders`' business."""
    folder = lib.parent
    record = folder / RECORD
    problem = _file_problem(record)
    if problem == "missing":
        return "no build record (built by an older version of exo, or removed)"
    if problem:
        return f"its build record is {problem}"
    problem = _file_problem(lib)
    if problem:
        return f"the library is {problem}"
    try:
        rec = json.loads(record.read_text())
        expected = (rec["format"], rec["key"], rec["library"], int(rec["size"]), rec["blake2b"])
    except (OSError, ValueError, KeyError, TypeError):
        return "its build record is unreadable"
    if expected[:3] != (_RECORD_FORMAT, folder.name, lib.name):
        return "its build record belongs to another library"
    try:
        with open(lib, "rb") as fh:
            data = fh.read()
    except OSError as exc:
        return f"the library cannot be read ({exc.strerror or type(exc).__name__})"
    if len(data) != expected[3] or _checksum(data) != expected[4]:
        return "its checksum does not match its build record (modified after it was built)"
    return None


def compile_functions(funcs: list[ca.Function], subdir: str, extra_sources: tuple[Path, ...] = (),
                      dims: str = "", root: Path | None = None, dry_run: bool = False,
                      fast: bool = False) -> Path | None:
    """Generate C for ``funcs`` (none: hand-written sources only) plus ``extra_sources``,
    compile one shared library and cache it under ``<root>/<subdir>/<hash>/libexo.so``
    with its build record; return its path (``dry_run``: the path if cached and matching
    its record, else None, compiling nothing).

    The hash covers the generated source, the extra sources, the compiler command and
    CasADi's version.  A cached library that does not match its record (or has none) is
    rebuilt with a :class:`LibraryRebuilt` warning; a cache folder others can write raises
    :class:`UnsafeFolder`.  Load the library with :func:`load_library`, which checks it
    once more just before loading.

    ``fast``: :data:`FAST_FLAGS` (-O3, fused multiply-adds) for code whose result need not
    match any other build's to the last bit (the training kernel), else :data:`CFLAGS`.
    """
    cc = find_compiler()
    if cc is None:
        raise CompilerMissing("no C compiler found (set CC or install gcc)")
    store = Path(os.path.abspath(root or artifacts_root()))
    base = (store / subdir).resolve()
    # generate and hash in the system's temporary folder, so a cached library is found
    # without writing anything under the artifacts (which may be read-only)
    with tempfile.TemporaryDirectory(prefix="exo-build-") as tmp:
        tmpdir = Path(tmp)
        names = []
        if funcs:
            cg = ca.CodeGenerator("exo_generated.c", {"with_header": True})
            for f in funcs:
                cg.add(f)
            cg.generate(str(tmpdir) + os.sep)
            names = ["exo_generated.c", "exo_generated.h"]
        if dims:
            (tmpdir / "exo_dims.h").write_text(dims)
            names.append("exo_dims.h")
        for src in extra_sources:
            shutil.copy(src, tmpdir / src.name)
            names.append(src.name)
        h = hashlib.sha256()
        sources = {}
        for name in names:
            data = (tmpdir / name).read_bytes()
            h.update(data)
            sources[name] = hashlib.sha256(data).hexdigest()
        flags, target = compile_flags(cc, fast=fast)
        h.update(" ".join([cc, *flags, ca.__version__]).encode() + target.encode())
        key = h.hexdigest()[:16]
        final = base / key
        lib = final / LIBRARY
        rebuild_reason = None
        if final.exists():
            check_folders(store / subdir / key, store)
            rebuild_reason = library_problem(lib)
            if rebuild_reason is None:
                return lib
        if dry_run:
            return None
        try:
            base.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ExoError(f"{base}: cannot create the kernel cache "
                           f"({exc.strerror or type(exc).__name__})") from None
        check_folders(store / subdir, store)
        c_files = [n for n in names if n.endswith(".c")]
        cmd = [cc, *flags, "-o", LIBRARY, *c_files, "-lm"]
        proc = _run_compiler(cmd, tmpdir)
        if proc.returncode != 0:
            raise ExoError(f"compiling {subdir} failed: {proc.stderr.strip()[:500]}")
        built = tmpdir / LIBRARY
        if target and not fast and fused_ops(built):  # the vectoriser fused: build it plain
            cmd = [cc, *CFLAGS, "-o", LIBRARY, *c_files, "-lm"]
            proc = _run_compiler(cmd, tmpdir)
            if proc.returncode != 0:
                raise ExoError(f"compiling {subdir} failed: {proc.stderr.strip()[:500]}")
            target = f"{target} (fused multiply-adds found: built without the native flags)"
        os.chmod(built, 0o755)  # never group- or world-writable, whatever the umask
        data = built.read_bytes()
        record = {"format": _RECORD_FORMAT, "key": key, "library": LIBRARY, "size": len(data),
                  "blake2b": _checksum(data), "command": cmd, "casadi": ca.__version__,
                  "key_sha256": h.hexdigest(), "sources": sources, "target": target}
        (tmpdir / RECORD).write_text(json.dumps(record, indent=1) + "\n")
        os.chmod(tmpdir / RECORD, 0o644)
        _publish(tmpdir, base, key, subdir)
        if rebuild_reason is not None:
            warnings.warn(LibraryRebuilt(lib, rebuild_reason), stacklevel=2)
        return lib


def _run_compiler(cmd: list[str], cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)


def _publish(tmpdir: Path, base: Path, key: str, subdir: str) -> None:
    """Copy the finished build (library and record together) next to ``base/key`` and
    rename it into place, so no reader sees a half folder; a folder already there that
    does not match its record is moved aside first (one that matches, from another
    process that finished first, is kept: it is identical)."""
    final = base / key
    staged = base / f".staged-{key}-{os.getpid()}"
    try:
        shutil.copytree(tmpdir, staged)
    except OSError as exc:
        shutil.rmtree(staged, ignore_errors=True)
        raise ExoError(f"{base}: cannot write the kernel cache "
                       f"({exc.strerror or type(exc).__name__})") from None
    stale = base / f".stale-{key}-{os.getpid()}"
    if final.exists() and library_problem(final / LIBRARY) is not None:
        try:
            os.rename(final, stale)
        except FileNotFoundError:  # another process moved it first
            pass
    try:
        os.rename(staged, final)
    except OSError:  # another process finished first: theirs is identical
        shutil.rmtree(staged, ignore_errors=True)
    shutil.rmtree(stale, ignore_errors=True)


def load_library(funcs: list[ca.Function], subdir: str, extra_sources: tuple[Path, ...] = (),
                 dims: str = "", root: Path | None = None, fast: bool = False) -> ctypes.CDLL:
    """:func:`compile_functions`' library, checked against its build record (and its
    folders against others' writes) right before ``ctypes.CDLL`` loads it; one that fails
    the check is rebuilt, never loaded."""
    return load_at(funcs, subdir, extra_sources, dims, root, fast)[0]


def load_at(funcs: list[ca.Function], subdir: str, extra_sources: tuple[Path, ...], dims: str,
          root: Path | None, fast: bool = False) -> tuple[ctypes.CDLL, Path]:
    """:func:`load_library`, with the loaded file's path (the kernels record it)."""
    store = root or artifacts_root()
    for _ in range(2):  # a second try when another process replaced it in between
        lib = compile_functions(funcs, subdir, extra_sources, dims, root, fast=fast)
        check_folders(Path(store) / subdir / lib.parent.name, store)
        problem = library_problem(lib)
        if problem is None:
            return ctypes.CDLL(str(lib)), lib
    raise ExoError(f"{lib}: {problem}, again just after it was rebuilt (is another process "
                   f"writing the {subdir} cache?)")
