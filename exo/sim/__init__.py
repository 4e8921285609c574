"""The closed loop of one case: what a controller is to the loop (the
:class:`~exo.sim.protocol.Controller` protocol and the
:class:`~exo.sim.protocol.Observation` it sees), one case resolved to numbers, the Python
loop (the reference the compiled loop is held to), the figures of merit, run series in HDF5,
and the plant rebuilt in MuJoCo and compared.
"""

__all__ = ["case", "crosscheck", "h5io", "metrics", "mjcf", "protocol", "simulator"]
