"""The package's structure, checked from the source: the import graph of the library, the
stages and the CLI has no cycle; the library knows neither the stages nor the CLI; no stage
imports another; imports inside functions are only of optional heavy dependencies (so an
import circle cannot hide behind one)."""

import ast
from collections import defaultdict
from pathlib import Path

from conftest import REPO

PACKAGES = ("exo", "stages", "exo_cli")
OPTIONAL = {"torch", "onnx", "onnxruntime", "matplotlib", "dask", "mujoco"}
"""Imported where used: the train, export, cluster and mujoco extras, and the figures' backend."""


def _modules() -> dict[str, Path]:
    mods = {}
    for pkg in PACKAGES:
        for f in sorted((REPO / pkg).rglob("*.py")):
            parts = f.relative_to(REPO).with_suffix("").parts
            mods[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = f
    return mods


def _imports(mods: dict[str, Path]):
    """``(top-level imports per module, [(module, line, imported) inside functions]``,
    names resolved to the project's modules where they are one (``from exo import x``)."""
    top, local = defaultdict(set), []
    for name, path in mods.items():
        def visit(node, in_function, name=name, path=path):
            for child in ast.iter_child_nodes(node):
                if isinstance(child, ast.Import | ast.ImportFrom):
                    if isinstance(child, ast.Import):
                        targets = [a.name for a in child.names]
                    else:
                        base = child.module or ""
                        if child.level:  # relative: from the module's own package up
                            pkg = name if path.name == "__init__.py" else name.rpartition(".")[0]
                            for _ in range(child.level - 1):
                                pkg = pkg.rpartition(".")[0]
                            base = f"{pkg}.{base}" if base else pkg
                        targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base
                                   for a in child.names]
                    for t in targets:
                        if in_function:
                            local.append((name, child.lineno, t))
                        else:
                            top[name].add(t)
                else:
                    visit(child, in_function or isinstance(child, ast.FunctionDef
                                                           | ast.AsyncFunctionDef))
        visit(ast.parse(path.read_text()), False)
    return top, local


def _project(name: str, mods) -> str | None:
    while name and name not in mods:
        name = name.rpartition(".")[0]
    return name or None


def test_the_import_graph_has_no_cycle():
    mods = _modules()
    top, _ = _imports(mods)
    graph = {m: {p for t in top[m] if (p := _project(t, mods)) and p != m} for m in mods}
    state: dict[str, int] = {}
    path: list[str] = []

    def dfs(m):
        state[m] = 1
        path.append(m)
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                raise AssertionError("import cycle: " + " -> ".join([*path[path.index(n):], n]))
            if n not in state:
                dfs(n)
        path.pop()
        state[m] = 2

    for m in sorted(mods):
        if m not in state:
            dfs(m)


def test_the_library_knows_neither_the_stages_nor_the_cli_and_no_stage_another():
    mods = _modules()
    top, local = _imports(mods)
    edges = [(m, t) for m, ts in top.items() for t in ts] + [(m, t) for m, _, t in local]
    bad = [(m, t) for m, t in edges
           if (m.split(".")[0] == "exo" and t.split(".")[0] in ("stages", "exo_cli"))
           or (m.startswith("stages.") and t.startswith("stages."))]
    assert not bad, bad


def test_imports_inside_functions_are_only_of_optional_heavy_dependencies():
    """The CLI is exempt: it imports a command's stage when that command runs, so that
    ``exo --help`` starts without CasADi and torch.  So are the controllers' modules
    (exo/control/): the schema imports them while it is built (exo.config.registry), so what
    they need to run (the model's CasADi, SciPy) they import when they run; the test
    below that imports every one of them with the schema catches a cycle they would make."""
    mods = _modules()
    _, local = _imports(mods)
    bad = [(m, line, t) for m, line, t in local
           if not m.startswith(("exo_cli", "exo.control.")) and t.split(".")[0] not in OPTIONAL]
    assert not bad, bad


def test_the_checks_see_a_planted_cycle(tmp_path, monkeypatch):
    """The cycle check is not vacuous: two modules importing each other are found."""
    import test_structure as me

    for pkg in PACKAGES:
        (tmp_path / pkg).mkdir()
    (tmp_path / "exo" / "a.py").write_text("from exo.b import x\n")
    (tmp_path / "exo" / "b.py").write_text("import exo.a\n")
    (tmp_path / "stages" / "s.py").write_text("def f():\n    from stages import t\n")
    (tmp_path / "stages" / "t.py").write_text("")
    monkeypatch.setattr(me, "REPO", tmp_path)
    try:
        me.test_the_import_graph_has_no_cycle()
    except AssertionError as exc:
        assert "exo.a -> exo.b -> exo.a" in str(exc)
    else:
        raise AssertionError("the planted cycle was not found")
    try:
        me.test_the_library_knows_neither_the_stages_nor_the_cli_and_no_stage_another()
    except AssertionError as exc:
        assert "stages.t" in str(exc)
    else:
        raise AssertionError("the planted stage-to-stage import was not found")


def _private_reads(mods: dict[str, Path]) -> list[tuple[str, int, str]]:
    """``(module, line, expression)`` of every ``obj._name`` read or written in a module
    where ``obj`` is not ``self``/``cls`` and ``_name`` is not defined in that module (as an
    attribute it assigns, a class-level name, a method): another module's private state."""
    out = []
    for name, path in mods.items():
        tree = ast.parse(path.read_text())
        own = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
                own.add(node.name)
            elif isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store) and \
                    isinstance(node.value, ast.Name) and node.value.id in ("self", "cls"):
                own.add(node.attr)
            elif isinstance(node, ast.Assign | ast.AnnAssign):
                for t in node.targets if isinstance(node, ast.Assign) else [node.target]:
                    if isinstance(t, ast.Name):
                        own.add(t.id)
        for node in ast.walk(tree):
            if (isinstance(node, ast.Attribute) and node.attr.startswith("_")
                    and not node.attr.startswith("__") and node.attr not in own
                    and not (isinstance(node.value, ast.Name) and node.value.id in ("self", "cls"))):
                out.append((name, node.lineno, ast.unparse(node)))
    return out


def test_no_module_reads_another_modules_private_state():
    """A controller's insides are its own: the compiled loop builds its nodes through each
    controller's ``native_node``, the bench through the solver's public buffers."""
    bad = _private_reads(_modules())
    assert not bad, bad


def test_the_private_state_check_sees_a_planted_read(tmp_path, monkeypatch):
    import test_structure as me

    for pkg in PACKAGES:
        (tmp_path / pkg).mkdir()
    (tmp_path / "exo" / "a.py").write_text("class A:\n    def __init__(self):\n        self._x = 1\n")
    (tmp_path / "exo" / "b.py").write_text("def f(a):\n    return a._x + a.y\n")
    monkeypatch.setattr(me, "REPO", tmp_path)
    assert me._private_reads(me._modules()) == [("exo.b", 2, "a._x")]


def test_every_controller_module_imports_with_the_schema_alone():
    """What the local imports of exo/control/ could hide: a fresh interpreter imports the
    schema (which scans exo/control/ through the registry) without CasADi or SciPy, and then
    builds every registered controller's section."""
    import subprocess
    import sys

    code = ("import sys; import exo.config.schema as s; from exo.config import registry; "
            "print(sorted(registry.names())); "
            "print('casadi' in sys.modules, 'scipy.linalg' in sys.modules); "
            "[m() for m in registry.sections().values()]")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO)
    assert p.returncode == 0, p.stderr
    names, heavy = p.stdout.splitlines()
    assert "'lqr'" in names and "'ff'" in names
    assert heavy == "False False", "a controller module imports CasADi or SciPy at its top"


def _layer_breaches(mods: dict[str, Path]) -> list[tuple[str, int, str]]:
    """``(module, line, imported)`` of every import, at the top or inside a function, by a
    module of an exo package of one of a package after it in :data:`exo.LAYERS`."""
    from exo import LAYERS

    def layer(m):
        parts = m.split(".")
        return LAYERS.index(parts[1]) if parts[0] == "exo" and len(parts) > 1 else None

    top, local = _imports(mods)
    edges = [(m, 0, t) for m, ts in top.items() for t in ts] + local
    if "exo.config.registry" in mods:  # the registry's builds, named by string: control's own
        from exo.config import registry

        for spec in registry.controllers().values():
            target = spec.build.partition(":")[0] if isinstance(spec.build, str) \
                else spec.build.__module__
            edges.append(("exo.control.registered", 0, target))
    out = []
    for m, line, t in edges:
        target = _project(t, mods)
        if target and layer(m) is not None and layer(target) is not None \
                and layer(target) > layer(m):
            out.append((m, line, target))
    return sorted(out)


def test_each_package_imports_only_the_layers_below_it():
    """The library reads as a few layers of packages: every package of exo/ is in
    ``exo.LAYERS`` and imports (at its top or inside a function) only its own package and
    those before it."""
    from exo import LAYERS

    packages = sorted(p.name for p in (REPO / "exo").iterdir()
                      if (p / "__init__.py").is_file())
    assert sorted(LAYERS) == packages
    bad = _layer_breaches(_modules())
    assert not bad, bad


def test_the_layer_check_sees_a_planted_upward_import(tmp_path, monkeypatch):
    import test_structure as me

    for pkg in PACKAGES:
        (tmp_path / pkg).mkdir()
    for pkg in ("core", "model"):
        (tmp_path / "exo" / pkg).mkdir()
        (tmp_path / "exo" / pkg / "__init__.py").write_text("")
    (tmp_path / "exo" / "model" / "chain.py").write_text("X = 1\n")
    (tmp_path / "exo" / "core" / "errors.py").write_text("def f():\n    from exo.model.chain import X\n")
    (tmp_path / "exo" / "core" / "machine.py").write_text("from ..model import chain\n")
    monkeypatch.setattr(me, "REPO", tmp_path)
    assert me._layer_breaches(me._modules()) == [("exo.core.errors", 2, "exo.model.chain"),
                                                 ("exo.core.machine", 0, "exo.model.chain")]


def test_each_package_is_small_and_says_what_it_holds():
    """At most ~12 modules a package; each package's ``__init__`` is a docstring and an
    ``__all__`` naming its modules (so ``help(exo.sim)`` is its table of contents)."""
    for pkg in sorted(p for p in (REPO / "exo").iterdir() if (p / "__init__.py").is_file()):
        modules = sorted(f.stem for f in pkg.glob("*.py") if f.stem != "__init__")
        assert len(modules) <= 12, (pkg.name, len(modules))
        tree = ast.parse((pkg / "__init__.py").read_text())
        assert ast.get_docstring(tree), f"exo/{pkg.name}/__init__.py has no docstring"
        if pkg.name == "control":  # the registry's package: its modules are the controllers
            continue
        alls = [n.value for n in tree.body if isinstance(n, ast.Assign)
                and any(isinstance(t, ast.Name) and t.id == "__all__" for t in n.targets)]
        assert alls and sorted(ast.literal_eval(alls[0])) == modules, pkg.name



LONG = {
    "exo.config.schema": "the config schema: one section class per config section",
}
"""Modules over 500 lines, each with the one concept it holds: a module that grows past 500
lines is split or named here with its reason."""


def test_no_module_over_500_lines_unless_it_holds_one_concept():
    long = {m for m, f in _modules().items()
            if m.startswith("exo.") and len(f.read_text().splitlines()) > 500}
    assert long <= set(LONG), sorted(long - set(LONG))


def test_the_architecture_page_lists_every_package_and_module_in_layer_order():
    """docs/architecture.md's first block: the packages in ``exo.LAYERS`` order, under each
    exactly its modules (a module added, moved or removed without the page fails here)."""
    import re

    from exo import LAYERS

    text = (REPO / "docs" / "architecture.md").read_text()
    block = text.split("```")[1]
    listed: dict[str, set[str]] = {}
    for line in block.splitlines():
        if m := re.match(r"exo/(\w+)/", line):
            listed[m.group(1)] = set()
        elif (m := re.match(r"  (\w+)\.py\b", line)) and listed:
            listed[list(listed)[-1]].add(m.group(1))
    assert list(listed) == list(LAYERS)
    for pkg, modules in listed.items():
        assert modules == {f.stem for f in (REPO / "exo" / pkg).glob("*.py")
                           if f.stem != "__init__"}, pkg
