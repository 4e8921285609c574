"""What runs as compiled C: the hand-written sources (``csrc/``: the loop, the SQP driver, the
box QP, the coupled expert's step, the network and PI step, the fused training pass), the
compiler and the trusted cache of built libraries, every flat buffer and struct crossing
into C described once (its C text and its ctypes twin generated from it), and the closed
loop as one call into ``loop.c``. It imports only :mod:`exo.core`.
"""

__all__ = ["cbuild", "compiled_loop", "layout"]
