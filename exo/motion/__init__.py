"""The squats to track: the seeded squat families the paper's experiment draws (over the ankle,
leaning) and recorded squats (OpenSim ``.mot``/``.sto`` and CSV in, filtered, segmented and
checked; every run out as a ``.mot``).
"""

__all__ = ["files", "recorded", "trajectories"]
