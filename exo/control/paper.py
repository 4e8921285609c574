"""The paper's controllers and the project's PI baselines, declared for the registry.

Their classes and builds are :mod:`exo.hybrid`'s (expert, pi, learned: imported when one is
built, not when the schema is); the order here is the order of every table.
"""

from __future__ import annotations

from exo.config.registry import ControllerSpec, register

register(ControllerSpec(
    "nmpc", "NMPC", "exo.hybrid.expert:build_nmpc", evaluated=True, order=10,
    summary="the NMPC expert (Eqs. 2-3, 8-9)"))
register(ControllerSpec(
    "nmpc+pi", "NMPC + PI", "exo.hybrid.pi:build_nmpc_pi", evaluated=True, order=20,
    summary="Eq. 10's PI on the expert's output"))
register(ControllerSpec(
    "pi", "PI alone", "exo.hybrid.pi:build_pi", evaluated=True, order=30,
    summary="Eq. 10's PI on no base torque"))
register(ControllerSpec(
    "nmpc-dnn", "NMPC-DNN", "exo.hybrid.learned:build_dnn", learned=True, evaluated=True,
    order=40,
    summary="the trained network alone"))
register(ControllerSpec(
    "hybrid", "Hybrid NMPC-DNN-PI", "exo.hybrid.learned:build_hybrid", learned=True, evaluated=True,
    order=50,
    summary="the network plus Eq. 10's PI"))
