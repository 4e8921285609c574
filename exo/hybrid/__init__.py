"""The paper's controllers as the loop runs them: the NMPC, the PI law of Eq. 10 and NMPC + PI,
PI alone, the learned NMPC-DNN and the Hybrid NMPC-DNN-PI, the runtime guard, DAgger's
expert labels, and :func:`~exo.hybrid.controllers.make_controller`, which builds any
registered controller by name.
"""

__all__ = ["controllers"]
