"""Compiled libraries from the artifacts store are loaded only when they can be trusted:
checked against the build record written when they were built (rebuilt, never loaded, when
they do not match or have no record) and refused from folders that others can write.

The tests that tamper build their own library into a per-test temporary artifacts root
(``tmp_path``, 0700): the policy library (``csrc/policy.c``, a fraction of a second) and,
for the kernels' code-generation path, a one-line CasADi function compiled as
``kernels/`` (the real NMPC kernels take ~30 s to build, and the suite's shared copy under
artifacts/test-cache must never be damaged).  Only the no-recompile check of the real
kernels reads the shared cache, and it writes nothing there.
"""

from __future__ import annotations

import hashlib
import json
import os
import stat
import subprocess
import sys
import warnings

import casadi as ca
import pytest
from conftest import REPO

import exo.native.cbuild as cbuild
import exo.nmpc.kernels as kernels_mod
from exo.native.cbuild import LIBRARY, RECORD, LibraryRebuilt, UnsafeFolder
from exo.native.layout import HYBRID_OUT, OBS, PI_PAR, c_header
from exo.net.policy import POLICY_C

KINDS = ["policies", "kernels"]


def sources(kind: str):
    """``load_library``'s arguments (after ``funcs``) for the policy library or a tiny
    generated kernel library."""
    if kind == "policies":
        return [], "policies", (POLICY_C,), c_header(OBS, PI_PAR, HYBRID_OUT)
    x = ca.SX.sym("x", 2)
    return [ca.Function("exo_tiny", [x], [2 * x], ["x"], ["y"])], "kernels", (), ""


def build(kind: str, root):
    funcs, subdir, extra, dims = sources(kind)
    return cbuild.load_library(funcs, subdir, extra, dims, root)


def built_lib(kind: str, root):
    """The one library folder's ``libexo.so`` under ``root/kind``."""
    (folder,) = [f for f in (root / kind).iterdir() if not f.name.startswith(".")]
    return folder / LIBRARY


def blake2b(path) -> str:
    return hashlib.blake2b(path.read_bytes(), digest_size=32).hexdigest()


def recorded(lib) -> str:
    return json.loads((lib.parent / RECORD).read_text())["blake2b"]


@pytest.fixture
def compiles(monkeypatch):
    """Every compiler run in this test, counted (the library's build hook)."""
    calls = []
    real = cbuild._run_compiler

    def counting(cmd, cwd):
        calls.append(cmd)
        return real(cmd, cwd)

    monkeypatch.setattr(cbuild, "_run_compiler", counting)
    return calls


@pytest.fixture
def loads(monkeypatch):
    """Every ``ctypes.CDLL`` in this test, with the checksum of the file at that moment,
    so a test can show which bytes were loaded."""
    seen = []
    real = cbuild.ctypes.CDLL

    def spy(name, *args, **kwargs):
        seen.append((name, hashlib.blake2b(open(name, "rb").read(), digest_size=32).hexdigest()))
        return real(name, *args, **kwargs)

    monkeypatch.setattr(cbuild.ctypes, "CDLL", spy)
    return seen


def flip_a_byte(lib) -> None:
    """Replace the library by a copy with one byte flipped (same size).  A new file renamed
    over the old one: rewriting the file in place would change the pages of the copy this
    very process has mapped (the first build loaded it), and crash it at exit."""
    data = bytearray(lib.read_bytes())
    data[len(data) // 2] ^= 0xFF
    tmp = lib.with_name(lib.name + ".tampered")
    tmp.write_bytes(bytes(data))
    tmp.chmod(lib.stat().st_mode)
    os.replace(tmp, lib)


@pytest.mark.parametrize("kind", KINDS)
def test_a_library_modified_after_its_build_is_rebuilt_and_never_loaded(tmp_path, kind, compiles,
                                                                       loads):
    """The attack (or corruption) the record is for: same path, same size, other bytes.
    The next load must notice, say so, rebuild, and load only the rebuilt bytes; both the
    policy library and the generated kernels go through the same loader."""
    build(kind, tmp_path)
    lib = built_lib(kind, tmp_path)
    size = lib.stat().st_size
    flip_a_byte(lib)
    tampered = blake2b(lib)
    assert lib.stat().st_size == size and tampered != recorded(lib)
    compiles.clear()
    loads.clear()
    with pytest.warns(LibraryRebuilt, match="checksum does not match"):
        build(kind, tmp_path)
    assert len(compiles) == 1  # a fresh build happened
    assert blake2b(lib) == recorded(lib) != tampered  # the folder holds a matching library again
    assert [c for _, c in loads] == [recorded(lib)]  # and only the rebuilt bytes were loaded
    assert not [f for f in (tmp_path / kind).iterdir() if f.name.startswith(".")]  # no leftovers


@pytest.mark.parametrize("kind", KINDS)
def test_a_library_without_its_build_record_is_rebuilt(tmp_path, kind, compiles, loads):
    """A library with no record (built by an older version, or the record removed to hide
    a change) cannot be checked, so it is treated like a mismatch."""
    build(kind, tmp_path)
    lib = built_lib(kind, tmp_path)
    (lib.parent / RECORD).unlink()
    compiles.clear()
    loads.clear()
    with pytest.warns(LibraryRebuilt, match="no build record"):
        build(kind, tmp_path)
    assert len(compiles) == 1
    assert blake2b(lib) == recorded(lib)
    assert [c for _, c in loads] == [recorded(lib)]


def test_the_cached_check_reports_a_mismatch_as_not_cached_and_changes_nothing(tmp_path, compiles):
    """``library_cached`` (the CLI's "compiling..." decision) runs compile_functions with
    dry_run: a mismatching library is "not cached" (so the CLI announces the build), and
    the check itself neither compiles nor rewrites anything."""
    funcs, subdir, extra, dims = sources("policies")
    build("policies", tmp_path)
    lib = built_lib("policies", tmp_path)
    assert cbuild.compile_functions(funcs, subdir, extra, dims, tmp_path, dry_run=True) == lib
    flip_a_byte(lib)
    tampered = blake2b(lib)
    compiles.clear()
    assert cbuild.compile_functions(funcs, subdir, extra, dims, tmp_path, dry_run=True) is None
    assert compiles == [] and blake2b(lib) == tampered


def test_a_library_file_others_can_write_is_rebuilt(tmp_path, compiles):
    """Anyone could have changed a file others can write after the check, so it is not
    trusted even when it matches; the rebuilt file is the owner's alone.  (A group write bit
    is trusted only for the user's own private group: see the umask 002 test.)"""
    build("policies", tmp_path)
    lib = built_lib("policies", tmp_path)
    lib.chmod(0o757)
    compiles.clear()
    with pytest.warns(LibraryRebuilt, match="writable by others"):
        build("policies", tmp_path)
    assert len(compiles) == 1
    assert not lib.stat().st_mode & (stat.S_IWGRP | stat.S_IWOTH)


@pytest.mark.parametrize("where", ["library folder", "cache folder", "artifacts root"])
def test_a_world_writable_folder_is_refused(tmp_path, where, compiles, loads):
    """Whoever can write a folder on the way can swap the library and its record together,
    which no checksum detects: refuse, in one line naming the folder and its mode, and load
    nothing.  (pytest's tmp_path is 0700, so only the chmod makes it unsafe.)"""
    build("policies", tmp_path)
    lib = built_lib("policies", tmp_path)
    folder = {"library folder": lib.parent, "cache folder": lib.parent.parent,
              "artifacts root": tmp_path}[where]
    folder.chmod(folder.stat().st_mode | stat.S_IWOTH)
    loads.clear()
    compiles.clear()
    try:
        with pytest.raises(UnsafeFolder) as exc:
            build("policies", tmp_path)
    finally:
        folder.chmod(folder.stat().st_mode & ~stat.S_IWOTH)
    msg = str(exc.value)
    assert msg.startswith(f"{folder}: has mode ") and "(others can write it)" in msg
    assert "\n" not in msg
    assert loads == [] and compiles == []


def test_a_folder_owned_by_another_user_is_refused(tmp_path, loads):
    """Another user owns (and so can rewrite) that folder whatever its mode; root may
    (it can write anything anyway).  Needs root to chown, as the suite runs."""
    if os.geteuid() != 0:
        pytest.skip("chown needs root")
    build("policies", tmp_path)
    lib = built_lib("policies", tmp_path)
    os.chown(lib.parent, 12345, -1)
    loads.clear()
    with pytest.raises(UnsafeFolder, match=r"owned by another user \(uid 12345"):
        build("policies", tmp_path)
    assert loads == []


def test_an_intact_library_loads_without_recompiling(tmp_path, compiles):
    """The cache still works: a matching library is loaded as it is, with no warning."""
    build("policies", tmp_path)
    lib = built_lib("policies", tmp_path)
    before = lib.stat()
    compiles.clear()
    with warnings.catch_warnings():
        warnings.simplefilter("error", LibraryRebuilt)
        build("policies", tmp_path)
    assert compiles == []
    after = lib.stat()
    assert (after.st_ino, after.st_mtime_ns) == (before.st_ino, before.st_mtime_ns)


def test_the_shared_kernels_load_without_recompiling(kernels, root, compiles):
    """The suite's shared NMPC kernels (built, with their record, by the session fixture)
    are found through the per-test root's link to the shared cache, which passes the
    folder checks, and are not rebuilt: the shared cache keeps saving the ~30 s build."""
    lib = kernels_mod.build_library(kernels.substeps, kernels.prediction_horizon,
                                    kernels.control_horizon, root)
    assert compiles == []
    assert cbuild.library_problem(lib) is None
    assert kernels_mod.library_cached(kernels.substeps, kernels.prediction_horizon,
                                      kernels.control_horizon, root)


def test_a_second_process_loads_the_built_library_without_recompiling(tmp_path):
    """The cache is for other processes too: a fresh interpreter finds the library this
    one built and loads it unchanged (same file, no rebuild warning)."""
    build("policies", tmp_path)
    lib = built_lib("policies", tmp_path)
    before = [(p.stat().st_ino, p.stat().st_mtime_ns) for p in (lib, lib.parent / RECORD)]
    p = subprocess.run([sys.executable, "-c", "from exo.net.policy import policy_library as p; p()"],
                       cwd=REPO, env={**os.environ, "EXO_ARTIFACTS": str(tmp_path)},
                       capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    assert "rebuilt" not in p.stderr
    assert [(q.stat().st_ino, q.stat().st_mtime_ns) for q in (lib, lib.parent / RECORD)] == before


def test_a_group_writable_store_of_a_private_group_is_accepted(tmp_path):
    """umask 002 (Ubuntu's default for users) makes the folders exo creates 0775; with the
    user's own private group that lets no one else write, so they must not be refused."""
    if not cbuild._private_group(os.getgid()):
        pytest.skip("this user's primary group has other members")
    root = tmp_path / "store"
    root.mkdir()
    script = ("from exo.net.policy import policy_library; policy_library(); print('loaded')")
    p = subprocess.run(["bash", "-c", f"umask 002; {sys.executable} -c \"{script}\""],
                       env={**os.environ, "EXO_ARTIFACTS": str(root)}, capture_output=True,
                       text=True)
    assert p.returncode == 0 and "loaded" in p.stdout, p.stderr[-500:]
    assert stat.S_IMODE((root / "policies").stat().st_mode) & stat.S_IWGRP
