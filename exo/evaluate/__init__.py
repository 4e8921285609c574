"""Judging controllers beyond one run: the pre-run NMPC loop check (the closed loop linearised
at standing), the population evaluation (heights × BMIs × squats, in parallel) and the
robustness margins (delay, lag, strap stiffness).
"""

__all__ = ["margins", "population", "stability"]
