"""The bodies and the plant: the planar three-link chains (Winter's segments, the slender
robot), the coupled plant as one ODE and its RK4 step, the plant's modes and the substep
they set, the world as it is (sensors, actuator, straps, drawn per run) and the person's
gravity identified from static poses.
"""

__all__ = ["calibration", "chain", "dynamics", "plant_modes", "world"]
