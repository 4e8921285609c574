"""The names the schema, the stages and the report share, each listed once.

A low-level module (no imports beyond the standard library): the config schema derives
its allowed values from these (``Literal[CONTROLLERS]``), the controllers, the network and
the stages use the same tuples, so a new controller or input set is added in one place.
"""

from __future__ import annotations

CONTROLLERS = ("nmpc", "nmpc+pi", "pi", "nmpc-dnn", "hybrid")
"""Every controller ``exo evaluate`` can run, by name (the human alone is ``none``)."""
LEARNED = ("nmpc-dnn", "hybrid")
"""The controllers that need a trained network."""
CONTROLLER_LABELS = {"nmpc": "NMPC", "nmpc+pi": "NMPC + PI", "pi": "PI alone",
                     "nmpc-dnn": "NMPC-DNN", "hybrid": "Hybrid NMPC-DNN-PI",
                     "none": "human alone"}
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
