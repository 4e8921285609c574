"""What gen-data plans and writes: the rollout plan (the grid or the population's draws) and
the HDF5 dataset format, written and read there only.
"""

__all__ = ["dataset", "plan"]
