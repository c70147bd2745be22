"""python -m sitl: run the simulated PX4 autopilot (also `clover-stsmc sitl`)."""

from __future__ import annotations

import argparse
import logging
import math
import signal
import sys

from clover_stsmc.errors import LEVELS, UserError, setup_logging

log = logging.getLogger("sitl")  # not __name__: "__main__" under python -m sitl
COMPILING = ("compiling the simulator's kernels (first run after an install only: 15-40 s here, a few minutes "
             "on a Raspberry Pi)...")


def kernels_cached() -> bool | None:
    """Whether this version's physics kernels are in the cache (None: numba's own folder, unknown)."""
    from clover_stsmc import _jit

    folder = _jit.cache_folder()
    return None if folder is None else any(folder.glob("sitl*/physics.*.nbi"))


def build_parser(prog: str = "python -m sitl") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=prog, description="Simulated PX4 autopilot (v1.15 semantics) over MAVLink/UDP.")
    p.add_argument("--scenario", default=None, help="scenario YAML (disturbances, noise, failures)")
    p.add_argument("--airframe", default=None, help="airframe name or YAML (default: the scenario's, else sih, as dirty as PX4's SIH; "
                                                           "clover4 for the Clover's own)")
    p.add_argument("--estimator", default=None,
                   help="what LOCAL_POSITION_NED carries: the truth, or a PX4-like estimate (sitl/estimator.py; "
                        "default: the scenario's, else px4-sih; truth for the clean simulator)")
    p.add_argument("--vision-feed-hz", type=float, default=None,
                   help="--estimator vision: feed EKF2 an external vision of the truth at this rate, as motion "
                        "capture would (default: the scenario's, else none: the node's camera feeds it)")
    p.add_argument("--instance", type=int, default=0, help="PX4 SITL instance: binds 14580+i, sends to 14540+i")
    p.add_argument("--bind", default=None, help="HOST:PORT to bind (default 127.0.0.1:14580+i)")
    p.add_argument("--remote", default=None, help="HOST:PORT to send to (default 127.0.0.1:14540+i)")
    p.add_argument("--truth-port", type=int, default=None, help="send ground truth as JSON lines to this UDP port")
    p.add_argument("--clock-port", type=int, default=None,
                   help="send the simulated time after every step to this UDP port (for a client on sim time)")
    p.add_argument("--speed", default="1", help="1 = real time, k = k times faster, max = lockstep as fast as possible")
    p.add_argument("--duration-s", type=float, default=None)
    p.add_argument("--paper-disturbance", action="store_true", help="add the paper's (0.6, 0.4, 0.2) sin t")
    p.add_argument("--map", default=None, help="marker map for the synthetic downward camera (map, cmit or a file)")
    p.add_argument("--dictionary", default=None,
                   help="ArUco dictionary of a Clover .txt map's markers (default DICT_4X4_250), as the node's")
    p.add_argument("--camera-info", default=None, help="camera_info YAML of the synthetic camera (default Clover 4.2)")
    p.add_argument("--camera-port", type=int, default=0, help="TCP port the camera's frames are served on")
    p.add_argument("--spawn-ned", default=None, help="N,E where the vehicle stands at start (metres)")
    p.add_argument("--signing-key", default=None, help="MAVLink 2 signing key file: sign all, refuse unsigned")
    p.add_argument("--fault", action="append", default=[], metavar="KIND[@AT[+FOR]][=VALUE]",
                   help="inject a fault, e.g. link_loss@12+5=0.3 (repeatable; see sitl/faults.py)")
    p.add_argument("--log-level", choices=LEVELS, default="info",
                   help="what the simulator logs to stderr (default info); level-prefixed for journald under systemd")
    return p


def make_server(args):
    from dataclasses import replace

    from .autopilot import Autopilot
    from .disturbances import DisturbanceConfig
    from .mavlink_server import Endpoint, SitlServer
    from .physics import VehicleBatch
    from .scenario import load_scenario
    from .vehicle import load_airframe

    sc = load_scenario(args.scenario)
    if args.estimator:
        from .estimator import MODELS
        if args.estimator not in MODELS:
            raise UserError(f"--estimator takes one of {', '.join(MODELS)}, got {args.estimator!r}")
        sc = replace(sc, estimator=MODELS[args.estimator])
    if args.paper_disturbance:
        sc = replace(sc, disturbance=replace(sc.disturbance,
                                             sinusoid_amplitude_mps2=DisturbanceConfig.paper().sinusoid_amplitude_mps2))
    af = load_airframe(args.airframe or sc.airframe)
    vb = VehicleBatch(af, 1, sc.rate_hz, disturbance=sc.disturbance, seed=sc.seed)
    spawn = sc.spawn_ned_m
    if args.spawn_ned:
        try:
            spawn = tuple(float(v) for v in args.spawn_ned.split(","))
            assert len(spawn) == 2
        except (ValueError, AssertionError):
            raise UserError(f"--spawn-ned takes N,E in metres, got {args.spawn_ned!r}")
    vb.state[:, 0:2] = spawn
    ap = Autopilot(vb, preflight_failure=sc.preflight_failure)
    i = args.instance
    try:
        bind = Endpoint.parse(args.bind) if args.bind else Endpoint("127.0.0.1", 14580 + i)
        remote = Endpoint.parse(args.remote) if args.remote else Endpoint("127.0.0.1", 14540 + i)
    except ValueError:
        raise UserError("--bind and --remote take HOST:PORT, e.g. 127.0.0.1:14580")
    truth = Endpoint("127.0.0.1", args.truth_port) if args.truth_port else None
    clock = Endpoint("127.0.0.1", args.clock_port) if args.clock_port else None
    if kernels_cached() is False:  # said after the arguments are checked: a bad one is one line
        log.info(COMPILING)
    try:
        key = None
        if args.signing_key:
            from clover_stsmc.signing import load_key
            key = load_key(args.signing_key)
        srv = SitlServer(ap, bind, remote, truth, position_noise_m=sc.position_noise_m,
                         attitude_noise_rad=sc.attitude_noise_rad, seed=sc.seed, signing_key=key,
                         clock=clock, estimator=sc.estimator,
                         vision_feed_hz=sc.vision_feed_hz if args.vision_feed_hz is None else args.vision_feed_hz)
        map_path = args.map or sc.map
        if map_path:
            from .camera import make_camera_server
            srv.camera = make_camera_server(map_path, args.camera_info or sc.camera_info, sc.camera,
                                            args.camera_port, sc.seed, args.dictionary)
        from .faults import FaultInjector, parse_fault_flag
        faults = sc.faults + tuple(parse_fault_flag(f) for f in args.fault)
        if faults:
            srv.faults = FaultInjector(srv, faults, sc.seed)
        return srv
    except OSError as exc:
        raise UserError(f"cannot bind {bind.host}:{bind.port} ({exc.strerror}); another SITL may hold it: "
                        f"use --instance or --bind")


def main(argv=None, prog: str = "python -m sitl") -> int:
    from clover_stsmc import _jit

    _jit.configure()  # the numba cache folder and LLVM's options (the physics' vectorizer threshold)
    args = build_parser(prog).parse_args(argv)
    setup_logging(args.log_level)
    try:
        speed = math.inf if args.speed == "max" else float(args.speed)
        if not speed > 0:
            raise ValueError
    except ValueError:
        print(f"{prog}: error: --speed takes a positive number or 'max', got {args.speed!r}", file=sys.stderr)
        return 2
    # The simulator does not share the node's cores: one thread for OpenCV (the camera renders on a
    # thread of its own), and the loop gets the GIL back from it within 0.5 ms, not Python's 5.
    import cv2

    cv2.setNumThreads(1)
    sys.setswitchinterval(5e-4)
    try:
        secs, compiled, _ = _jit.compile_report(lambda: setattr(args, "server", make_server(args)))
        server = args.server
    except UserError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    if compiled:
        log.info("kernels ready in %.1f s (%d compiled)", secs, compiled)
    if server.camera is not None and not math.isinf(speed):
        server.camera.camera.realtime = True  # the loop keeps its time; a late frame goes out late

    def stop(*_):
        server.running = False
    signal.signal(signal.SIGTERM, stop)
    # On stdout: what it listens on is the command's answer (a script waiting for it reads stdout).
    print(f"sitl: PX4 v1.15-like autopilot on {server.bind.host}:{server.bind.port} -> "
          f"{server.remote[0]}:{server.remote[1]}", flush=True)
    late = 0
    try:
        _, late, _ = _jit.compile_report(lambda: server.run(args.duration_s, speed))
    except KeyboardInterrupt:
        pass
    finally:
        server.close()
    achieved = getattr(server, "speed_achieved", None)
    if achieved is not None and achieved >= 0.9 * speed:  # below, the server warns
        log.info("ran at %.2fx real time (%d slips)", achieved, server.slips)
    if late:  # a kernel first called in flight stalls the loop for its compile
        log.warning("%d kernel(s) compiled after the start, in flight", late)
    return 0


if __name__ == "__main__":
    sys.exit(main())
