"""clover-stsmc: HOSMO + super-twisting sliding-mode position control for the COEX Clover 4.2.

Data path: frame -> pose (vision/) -> observer (control/observer.py) -> controller
(control/stsmc.py, control/pid.py) -> decoupling (control/decoupling.py) -> setpoint (MAVLink).
"""

__version__ = "0.1.0"
