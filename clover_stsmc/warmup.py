"""The kernel warm-up: compile, or load from the cache, every numba kernel a flight calls before it
flies. `clover-stsmc warm-up`, `fly`, `selfcheck` and the scripting API call it; it imports none
of them, so none of them imports another for it.

A first call of a kernel compiles it (cold, 60-190 ms each here, more on a Pi) or loads it from the
cache (~150 ms in all); inside a control tick either stops the setpoint stream PX4 fails safe on,
and in the simulator it holds its first heartbeat back.
"""

from __future__ import annotations

import logging
import sys

log = logging.getLogger(__name__)

COMPILING = "compiling the flight kernels: the first run after an install takes 10-60 s here, minutes on a Pi"
AHEAD = "; `clover-stsmc warm-up` does it ahead"


def _first_compile_listener(say, text: str):
    """A listener of numba's compile events (a cache load raises none) that says `text` once, at
    the first kernel that really compiles, and keeps the names of those compiled; None without
    numba."""
    try:
        from numba.core import event
    except ImportError:  # plain Python: nothing compiles
        return None

    class FirstCompile(event.Listener):
        def __init__(self):
            self.compiled: list[str] = []

        def on_start(self, ev):
            d = ev.data.get("dispatcher") if isinstance(ev.data, dict) else None
            f = getattr(d, "py_func", None)
            self.compiled.append(f"{f.__module__}.{f.__qualname__}" if f is not None else "?")
            if len(self.compiled) == 1 and say is not None:
                say(text)

        def on_end(self, ev):
            pass

    return FirstCompile()


def say_on_stderr(text: str):
    """For callers without the CLI's logging (a flight script): one line, at once."""
    print(f"clover-stsmc: {text}", file=sys.stderr, flush=True)


def _sitl_kernels(camera: bool):
    """What `fly --sitl`'s simulator calls before and in flight, as its process calls it: PX4's
    position controller, the physics and inner loop, the landed detector and the attitude it
    reports (Autopilot.warm_up), and with a camera the synthetic camera's render."""
    import numpy as np

    from sitl.autopilot import Autopilot
    from sitl.physics import VehicleBatch
    from sitl.scenario import load_scenario
    from sitl.vehicle import load_airframe

    sc = load_scenario(None)
    Autopilot(VehicleBatch(load_airframe(sc.airframe), 1, sc.rate_hz, disturbance=sc.disturbance)).warm_up()
    if camera:
        from sitl.camera import SyntheticCamera

        from .vision.camera import clover_camera
        from .vision.maps import load_map

        SyntheticCamera(load_map("cmit"), clover_camera()).render([4.5, 4.5, -1.5], np.eye(3))


def warm_kernels(cfg, controllers, sitl: bool = False, camera: bool = False, hint: bool = True,
                 say=None) -> tuple[float, int, int]:
    """Compile, or load from the cache, every kernel the node's loop calls (Node._warm_up, for each
    controller), the simulator's with sitl and its synthetic camera's with camera (a render costs
    seconds). At the first kernel that compiles, one line says so (`say`, default the log at
    info), with the hint of `clover-stsmc warm-up` unless that is the caller. Returns (s,
    compiled, loaded): kernel versions compiled and loaded from the cache."""
    from . import _jit
    from .node.flight import Node

    def work():
        for name in controllers:
            # The node's own list, on a node with nothing attached: _warm_up reads only its config.
            Node(cfg, None, None, None, None, None, name)._warm_up()
        if sitl:
            _sitl_kernels(camera)

    watch = _first_compile_listener(say or log.info, COMPILING + (AHEAD if hint else ""))
    if watch is None:
        secs, compiled, loaded = _jit.compile_report(work)
    else:
        from numba.core import event

        with event.install_listener("numba:compile", watch):
            secs, compiled, loaded = _jit.compile_report(work)
        if watch.compiled:
            log.debug("compiled: %s", ", ".join(sorted(set(watch.compiled))))
    # News when something compiled; with a warm cache only a debug line (a bad flag found after
    # this must still be the one line the user sees).
    log.log(logging.INFO if compiled else logging.DEBUG,
            f"kernels ready in {secs:.1f} s ({compiled} compiled, {loaded} loaded from the cache)")
    return secs, compiled, loaded
