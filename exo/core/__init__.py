"""The foundation every layer stands on: input errors and their hints, the CPU a figure was
measured on, the one progress protocol, content-addressed folders and checksums, and the one
executor of every fan-out (local processes or Dask). It imports nothing of exo.
"""

__all__ = ["artifacts", "errors", "machine", "parallel", "progress"]
