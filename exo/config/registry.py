"""Every controller exo can run, declared once: the registry the rest derives from.

A controller is one module of :mod:`exo.control` that calls :func:`register` with a
:class:`ControllerSpec`: its name, how tables name it, how to build it, the config
section it owns (a :class:`~exo.config.section.Strict` model, which becomes a top-level section
of the config under the controller's ``section`` name) and the config sections its build
reads.  From the registry come

* the names the schema accepts (``simulate.controller``, ``evaluation.population.controllers``,
  ``certify.controllers``, ``evaluation.controllers``), the learned ones, the labels of
  tables and figures (:mod:`exo.config.names`);
* the config sections every closed-loop stage's key reads (:func:`sections_read`): a
  registered section is in the key of evaluate, simulate and certify, left out while it
  holds its defaults, so adding a controller keeps every artifact made before it;
* the CLI's help and ``exo bench``'s list;
* :func:`exo.config.registry.make_controller`, which builds any of them by name.

Adding a controller is its module under ``exo/control/`` and its test: the package is
scanned on first use, so no list elsewhere names it.  The module is imported while the
schema is built, so it keeps its top level light (numpy, pydantic, :mod:`exo.config.section`):
what it needs to run (the simulator's types, SciPy) it imports inside its build.
"""

from __future__ import annotations

import importlib
import pkgutil
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class BuildInputs:
    """What a controller's build gets: the resolved config, the loop's compiled functions
    to share (or None) and, for a learned controller, the trained network and its input
    set.  A controller with a section of its own reads it with :meth:`section`."""

    cfg: Any
    """The resolved config (:class:`exo.config.schema.ExoConfig`: the registry sits below the
    schema, which is built from it, so it names no type of the layers above)."""
    kernels: Any = None
    """The loop's :class:`exo.nmpc.kernels.Kernels`, or None."""
    policy: Any = None
    """The trained :class:`exo.net.policy.NumpyPolicy`, or None."""
    input_set: str | None = None

    def section(self, name: str) -> Any:
        """The config section ``name`` (a registered controller's own, or a built-in one)."""
        return getattr(self.cfg, name)


@dataclass(frozen=True)
class ControllerSpec:
    """One controller as the rest of exo sees it."""

    name: str
    """How configs and the CLI name it (``simulate.controller``, ``--controller``)."""
    label: str
    """How tables and figures name it."""
    build: Callable[[BuildInputs], Any] | str
    """``build(inputs) -> controller`` (the members of :class:`exo.sim.protocol.Controller`),
    or ``"module:function"``, imported on first use (a heavy module stays out of the
    schema's import)."""
    summary: str = ""
    """One line for ``--help`` and the docs."""
    learned: bool = False
    """It needs a trained network (``exo train``)."""
    evaluated: bool = False
    """``exo evaluate`` runs it by default (the unseen case, the recorded squats, the
    population's default list): the paper's controllers and the PI baselines say so.  A
    controller added beside them leaves it False and runs where a config lists it
    (``evaluation.controllers``, ``evaluation.population.controllers``,
    ``certify.controllers``) or in ``exo simulate --controller``; making it True changes
    what every evaluation runs (their keys move with it, exo.config.cache_keys)."""
    section: str | None = None
    """The name of the config section it owns (None: none)."""
    section_model: type | None = None
    """That section's schema (its defaults are what a config without it means)."""
    reads: tuple[str, ...] = ()
    """Config sections or dotted fields its build reads beyond its own section (they are in
    every closed-loop stage's key already: the plant, ``nmpc``, ``hybrid``, ``guard``)."""
    order: int = 100
    """Where it stands in listings (the paper's controllers first)."""
    check: Callable[[Any, tuple[float, ...]], str | None] | None = None
    """``check(cfg, control_steps) -> problem | None``: what the config must hold for it to
    run at those control steps beyond its own section's field bounds (one line naming the
    field), checked with the config's other relations whenever the config may run it."""

    def builder(self) -> Callable[[BuildInputs], Any]:
        """The build function (importing its module on first use)."""
        if callable(self.build):
            return self.build
        module, _, attr = self.build.partition(":")
        return getattr(importlib.import_module(module), attr)


_REGISTRY: dict[str, ControllerSpec] = {}
_SCANNED = False


def register(spec: ControllerSpec) -> ControllerSpec:
    """Add ``spec`` (each name and each section once; ``none`` is the human alone)."""
    if spec.name == "none" or spec.name in _REGISTRY:
        raise ValueError(f"controller name {spec.name!r} is taken")
    if spec.section is not None:
        if spec.section_model is None:
            raise ValueError(f"controller {spec.name!r}: section {spec.section!r} without a model")
        taken = {s.section for s in _REGISTRY.values()}
        if spec.section in taken:
            raise ValueError(f"controller {spec.name!r}: config section {spec.section!r} is taken")
    _REGISTRY[spec.name] = spec
    return spec


def _scan() -> None:
    """Import every module of :mod:`exo.control` once (each registers its controllers); a
    module that fails to import leaves no half registry behind (the next call scans again
    and raises the same error)."""
    global _SCANNED
    if _SCANNED:
        return
    _SCANNED = True  # before the imports: a module that asks the registry while it loads
    before = dict(_REGISTRY)
    try:
        package = importlib.import_module("exo.control")
        for info in sorted(pkgutil.iter_modules(package.__path__), key=lambda m: m.name):
            importlib.import_module(f"{package.__name__}.{info.name}")
    except BaseException:
        _SCANNED = False
        _REGISTRY.clear()
        _REGISTRY.update(before)
        raise


def controllers() -> dict[str, ControllerSpec]:
    """Every registered controller by name, in listing order."""
    _scan()
    return dict(sorted(_REGISTRY.items(), key=lambda kv: kv[1].order))


def spec(name: str) -> ControllerSpec:
    """The controller ``name``; a ValueError naming the registered ones otherwise."""
    specs = controllers()
    if name not in specs:
        raise ValueError(f"unknown controller {name!r}; one of {', '.join(specs)}")
    return specs[name]


def names(*, learned: bool | None = None, evaluated: bool | None = None) -> tuple[str, ...]:
    """Registered names in listing order, optionally only the (not) learned or (not)
    evaluated-by-default ones."""
    return tuple(n for n, s in controllers().items()
                 if (learned is None or s.learned == learned)
                 and (evaluated is None or s.evaluated == evaluated))


def sections() -> dict[str, type]:
    """The config sections the registered controllers own, by section name."""
    return {s.section: s.section_model for s in controllers().values()
            if s.section is not None and s.section_model is not None}


def sections_read() -> tuple[str, ...]:
    """What every closed-loop stage's key reads for the registered controllers: their own
    sections and the fields their builds read."""
    out: list[str] = []
    for s in controllers().values():
        for path in ((s.section,) if s.section else ()) + s.reads:
            if path not in out:
                out.append(path)
    return tuple(out)


def help_line(*, none: bool = False) -> str:
    """The names for a CLI help text: ``nmpc | nmpc+pi | … (| none)``."""
    return " | ".join((*names(), *(("none",) if none else ())))


def make_controller(name: str, cfg: Any, kernels: Any, policy: Any = None,
                    input_set: str | None = None) -> Any:
    """A fresh controller by name (any registered one) for the resolved config ``cfg``: an
    :class:`exo.sim.protocol.Controller`.  ``kernels`` are the loop's compiled functions to
    share (:class:`exo.nmpc.kernels.Kernels`, or None); the learned ones need ``policy`` (a
    :class:`exo.net.policy.NumpyPolicy`) and its ``input_set``."""
    return spec(name).builder()(BuildInputs(cfg, kernels, policy, input_set))
