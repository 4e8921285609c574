"""Learning the expert: the parallel, resumable rollouts of gen-data and DAgger, fitting the
network (``exo train`` and DAgger's rounds) and its full-batch pass in one C sweep.
"""

__all__ = ["fused_train", "rollouts", "training"]
