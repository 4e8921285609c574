"""exo: the Hybrid NMPC-DNN-PI controller of a lower-limb exoskeleton, reproduced and
extended.

The library is a stack of packages, each importing only those below it
(:data:`LAYERS`, bottom first; ``tests/test_structure.py`` holds the import graph to it).
The one exception is by name, not by import: the controller registry
(:mod:`exo.config.registry`) scans :mod:`exo.control`, whose modules import what they run
on when they run.  ``docs/architecture.md`` says what each package holds.
"""

__version__ = "0.1.0"

LAYERS = ("core", "native", "config", "model", "motion", "net", "nmpc", "sim", "hybrid",
          "control", "data", "pipeline", "evaluate", "learn", "report", "export")
"""exo's packages, bottom first: a module may import from its own package and those before
it, never from one after it."""
