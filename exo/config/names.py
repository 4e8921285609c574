"""The names the schema, the stages and the report share, each listed once.

The controllers' names, which of them are learned and how tables name them come from the
registry (:mod:`exo.config.registry`: one module of :mod:`exo.control` per controller); the
networks' input sets are listed here.  The schema derives its allowed values from these
(``Literal[CONTROLLERS]``).
"""

from __future__ import annotations

from exo.config import registry

CONTROLLERS: tuple[str, ...] = registry.names()
"""Every registered controller, by name (the human alone is ``none``)."""
EVALUATED: tuple[str, ...] = registry.names(evaluated=True)
"""The controllers ``exo evaluate`` runs by default: the paper's and the PI baselines."""
LEARNED: tuple[str, ...] = registry.names(learned=True)
"""The controllers that need a trained network."""
CONTROLLER_LABELS: dict[str, str] = {
    **{n: s.label for n, s in registry.controllers().items()}, "none": "human alone"}
"""How tables and figures name each controller (and the human alone, ``none``)."""

_PAPER = ("theta_r", "dtheta_r", "T_int", "T_intd")
INPUT_SETS: dict[str, tuple[str, ...]] = {
    "paper": _PAPER,
    "paper+prev": (*_PAPER, "T_R_prev"),
    "paper+body": (*_PAPER, "body"),
    "paper+step": (*_PAPER, "control_step"),
    "paper+body+step": (*_PAPER, "body", "control_step"),
}
"""The networks' input sets, by field; every set starts with the paper's 12 inputs."""
