"""The paper's expert: the NMPC problem (Eqs. 2–3, 8–9), the generated functions the NMPC and
the loop evaluate (one shared library per plant substeps and horizons), its disturbance
observer, its Gauss–Newton SQP and IPOPT solvers and the outcome of a solve.
"""

__all__ = ["kernels", "observer", "problem", "result", "solver"]
