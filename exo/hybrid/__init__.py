"""The paper's controllers as the loop runs them: the NMPC (``expert``), the PI law of Eq. 10
with NMPC + PI and PI alone (``pi``), the learned NMPC-DNN and Hybrid NMPC-DNN-PI behind
the runtime guard (``learned``) and DAgger's expert labels (``labels``).  Any registered
controller is built by name with :func:`exo.config.registry.make_controller`.
"""

__all__ = ["expert", "labels", "learned", "pi"]
