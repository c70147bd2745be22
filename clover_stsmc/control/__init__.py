"""The control core: pure math, no I/O. observer -> controller -> decoupling."""

from .controller import ControlOutput, PidController, PositionController, Reference, StsmcController
from .decoupling import AttitudeSetpoint, ThrustLimits, decouple
from .observer import ObserverState, hosmo_predict, hosmo_update

__all__ = [
    "AttitudeSetpoint", "ControlOutput", "ObserverState", "PidController", "PositionController", "Reference",
    "StsmcController", "ThrustLimits", "decouple", "hosmo_predict", "hosmo_update",
]
