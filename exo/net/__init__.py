"""The network: the torch MLP, its scalers and its model files, and inference without torch
(numpy, the C step, the CasADi expression the tests hold them to).
"""

__all__ = ["network", "policy"]
