"""What a config can say: the schema with its units (a section per registered controller), the
base of every section, the controller registry the names, the schema and the keys derive
from, the controller names and input sets, the config part of every cache key and the names
of recorded squats. Reading a file, overrides and cross-field checks are
:mod:`exo.pipeline.load`'s.
"""

__all__ = ["cache_keys", "names", "references", "registry", "schema", "section"]
