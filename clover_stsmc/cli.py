"""Command line: the imperative shell around the pure core."""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import sys
from pathlib import Path

from .errors import LEVELS, UserError, setup_logging
from .warmup import warm_kernels

log = logging.getLogger(__name__)


class _Parser(argparse.ArgumentParser):
    """argparse that reports a bad flag on one line, exit 2."""

    def error(self, message):  # noqa: D401
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def bounded(kind, lo=-math.inf, hi=math.inf, lo_open=False):
    def parse(text: str):
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a {kind.__name__}, got {text!r}")
        if isinstance(v, float) and not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
        if v < lo or v > hi or (lo_open and v == lo):
            raise argparse.ArgumentTypeError(f"must lie in {'(' if lo_open else '['}{lo:g}, {hi:g}], got {text}")
        return v
    return parse


def _add_sim(sub):
    p = sub.add_parser("sim", help="fly the paper's simulation on the translational model (24)",
                       description="Reproduce the paper's Section VII: the helix under (0.6, 0.4, 0.2) sin t "
                                   "disturbances, with figures 2-5 and metrics.")
    p.add_argument("--scenario", choices=["paper-helix"], default="paper-helix")
    p.add_argument("--controller", choices=["stsmc", "pid"], default=None, help="default: from --config, else stsmc")
    p.add_argument("--config", type=Path, default=None, help="configuration YAML (control: section)")
    p.add_argument("--rate-hz", type=bounded(float, 10, 1000), default=None, help="loop rate (default 100)")
    p.add_argument("--duration-s", type=bounded(float, 10, 3600, lo_open=True), default=60.0,
                   help="flight time; metrics use t >= 10 s (default 60)")
    p.add_argument("--noise-m", type=bounded(float, 0, 1), default=0.0, help="position noise std (default 0)")
    p.add_argument("--start", choices=["zero", "on-trajectory"], default="zero",
                   help="zero: vehicle and observer at rest at the origin (the paper); "
                        "on-trajectory: at the helix start")
    p.add_argument("--hover-error", type=bounded(float, -0.5, 0.5), default=0.0,
                   help="node's hover throttle off by this fraction (0.2 = 20%% high)")
    p.add_argument("--smoothing", choices=["sat", "sign"], default=None,
                   help="observer disturbance channel for the metrics and figure 2 (both are flown for figs 4/5)")
    p.add_argument("--seed", type=bounded(int, 0), default=0)
    p.add_argument("--out", type=Path, default=Path("sim-out"), help="folder for the figures (default sim-out)")
    p.add_argument("--json", type=Path, default=None, help="write the metrics here")
    p.add_argument("--no-figures", action="store_true")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=_cmd_sim)


def _fmt_summary(m: dict) -> str:
    settle = "never" if m["settling_time_s"] is None else f"{m['settling_time_s']:.2f} s"
    return (f"{m['controller']:<6} {m['smoothing']:<4} {m['rate_hz']:g} Hz | rms {m['rms_position_error_m'] * 1e3:.3f} mm"
            f" | max {m['max_position_error_m'] * 1e3:.3f} mm | xi rms {m['rms_disturbance_error_mps2']:.4f} m/s²"
            f" | settle {settle} | TV {m['control_total_variation']:.2f} /s")


def _cmd_sim(args) -> int:
    from .config import load_config, paper_design, with_overrides
    from .progress import Progress
    from .sim import paper

    if not args.no_figures:
        from .plot import require_plots
        require_plots("the figures (or --no-figures)")
    cfg = load_config(args.config)
    scenario = paper.PaperScenario(duration_s=args.duration_s, start=args.start, hover_error=args.hover_error,
                                   noise_m=args.noise_m, seed=args.seed)
    control = cfg.control
    if args.config is None:
        # The paper's disturbance is known: state its bound, as a user would.
        control = with_overrides(paper_design(control), disturbance_rate_bound_mps3=scenario.disturbance_rate_bound_mps3(),
                                 position_noise_m=args.noise_m)
    control = with_overrides(control, rate_hz=args.rate_hz, controller=args.controller, smoothing=args.smoothing)
    primary = control.smoothing
    results, table = {}, {}
    for sm in dict.fromkeys([primary, "sign", "sat"]):
        prog = Progress(f"{control.controller} {sm}", args.quiet)
        results[sm] = paper.run(scenario, with_overrides(control, smoothing=sm), progress=prog)
        prog.close()
        table[sm] = paper.metrics(results[sm])
    m = dict(table[primary])
    m["scenario"] = args.scenario
    m["start"] = args.start
    m["noise_m"] = args.noise_m
    m["hover_error"] = args.hover_error
    m["duration_s"] = args.duration_s
    m["by_smoothing"] = table
    figs = [] if args.no_figures else paper_figures(results, primary, args.out)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(m, indent=2) + "\n")
    if not args.quiet:
        for sm in table:
            print(_fmt_summary(table[sm]))
        if figs:
            print(f"figures: {', '.join(str(f) for f in figs)}")
    return 0


def paper_figures(results, primary, out: Path):
    from .sim.figures import write_paper_figures
    try:
        return write_paper_figures(results, primary, out)
    except OSError as exc:
        raise UserError(f"cannot write figures to {out}: {exc.strerror}; choose another --out")


def _add_fly(sub):
    p = sub.add_parser("fly", help="fly a mission with PX4 in OFFBOARD (or a dry run with --sitl)",
                       description="Take off, fly one trajectory under HOSMO + STSMC, let PX4 land. "
                                   "Exits 0 after a landing and disarm.")
    p.add_argument("--config", type=Path, default=None, help="configuration YAML (control: and node: sections)")
    p.add_argument("--connection", default=None, help="udpin:127.0.0.1:14540 (default), udpout:HOST:PORT, "
                                                      "tcp:HOST:PORT, serial:/dev/ttyAMA0:921600, /dev/ttyACM0")
    p.add_argument("--signing-key", default=None, help="MAVLink 2 signing key file (chmod 600); unsigned traffic is refused")
    p.add_argument("--target-system", type=bounded(int, 1, 255), default=None, help="PX4 system id to fly")
    p.add_argument("--pose", choices=["mavlink", "sitl", "aruco"], default=None,
                   help="position source (default mavlink; aruco with --map; with --sitl: mavlink on a PX4-like "
                        "estimate, sitl on --estimator truth)")
    p.add_argument("--map", default=None, help="--pose aruco: marker map (.yaml, Clover .txt, or shipped: map, cmit)")
    p.add_argument("--dictionary", default=None, help="--map: ArUco dictionary of a Clover .txt map, which cannot "
                                                      "name it (default DICT_4X4_250; a .yaml map names its own)")
    p.add_argument("--camera", default=None, help="--pose aruco: /dev/video0, gst:PIPELINE, video file, image folder, "
                                                  "sitl:HOST:PORT (a simulator's camera)")
    p.add_argument("--camera-info", default=None, help="--pose aruco: ROS camera_info YAML (default Clover 4.2)")
    p.add_argument("--http", default=None, metavar="HOST:PORT",
                   help="--pose aruco: serve the live camera page here during the flight (as clover-stsmc vision)")
    p.add_argument("--controller", choices=["stsmc", "pid"], default=None)
    p.add_argument("--rate-hz", type=bounded(float, 10, 500), default=None, help="control loop rate (default 100)")
    p.add_argument("--mission", type=Path, default=None, help="mission YAML (overrides the trajectory flags)")
    p.add_argument("--trajectory", choices=["helix", "circle", "figure8", "hover"], default=None)
    p.add_argument("--radius-m", type=bounded(float, 0, 50), default=None)
    p.add_argument("--pitch-m", type=bounded(float, -5, 5), default=None, help="helix climb per radian")
    p.add_argument("--omega-rad-s", type=bounded(float, 0, 10, lo_open=True), default=None)
    p.add_argument("--altitude-m", type=bounded(float, 0.2, 50), default=None, help="above the take-off point")
    p.add_argument("--duration-s", type=bounded(float, 0, 3600, lo_open=True), default=None)
    p.add_argument("--sitl", action="store_true", help="dry run: start the simulated PX4 and fly against it")
    p.add_argument("--sitl-scenario", default=None, help="simulator scenario YAML for --sitl")
    p.add_argument("--estimator", default=None,
                   help="--sitl: truth, px4-sih, optical-flow or vision: what the simulated PX4's EKF2 has and "
                        "publishes (default px4-sih, an EKF2 on GPS and baro, flown with --pose mavlink; with --pose "
                        "aruco optical-flow, a Clover's flow and rangefinder; vision: EKF2 on vision alone, no "
                        "position until the camera feeds it; truth: the clean simulator, flown on --pose sitl)")
    p.add_argument("--airframe", default=None, help="--sitl: simulated airframe (default sih, PX4 SIH's quad; clover4, "
                                                    "or a YAML)")
    p.add_argument("--paper-disturbance", action="store_true", help="--sitl: add the paper's (0.6, 0.4, 0.2) sin t")
    p.add_argument("--speed", default="1", help="--sitl: 1 real time, k faster, max = in-process lockstep")
    p.add_argument("--sim-clock", type=bounded(int, 1, 65535), default=None, metavar="PORT",
                   help="fly on a simulator's clock (clover-stsmc sitl --clock-port PORT) instead of the wall "
                        "clock; for a simulator started by hand (--sitl does this itself)")
    p.add_argument("--log", type=Path, default=None, help="flight log CSV (default flight-logs/flight-DATE.csv)")
    p.add_argument("--out", type=Path, default=None, help="write the figures of the flight here")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=_cmd_fly)


def _cmd_fly(args) -> int:
    from dataclasses import replace

    from .config import load_config, with_overrides
    from .node import run
    from .node.mission import Mission, load_mission

    cfg = load_config(args.config)
    node_kw = {}
    if args.connection:
        node_kw["connection"] = args.connection
    if args.target_system:
        node_kw["target_system"] = args.target_system
    if args.signing_key:
        node_kw["signing_key"] = args.signing_key
    # A map means the camera flies; a dry run without one flies on the simulator's truth.
    dirty = args.sitl and _sitl_estimator(args) not in (None, "truth")
    # ... and one with an estimate flies on what PX4 publishes, as on a real vehicle.
    pose = args.pose or ("aruco" if args.map else ("mavlink" if dirty else ("sitl" if args.sitl else None)))
    if pose:
        node_kw["pose"] = pose
    vis_kw = {k: v for k, v in dict(map=args.map, dictionary=args.dictionary, camera=args.camera,
                                    camera_info=args.camera_info).items()
              if v is not None}
    cfg = replace(cfg, node=replace(cfg.node, **node_kw), vision=replace(cfg.vision, **vis_kw),
                  control=with_overrides(cfg.control, rate_hz=args.rate_hz, controller=args.controller))
    if cfg.vision.map:
        from .vision.maps import load_map
        load_map(cfg.vision.map, cfg.vision.dictionary)  # a bad map fails here, before anything starts
    if cfg.vision.camera_info:
        from .vision.camera import load_camera_info
        load_camera_info(cfg.vision.camera_info)
    if cfg.vision.camera and Path(cfg.vision.camera).is_dir():
        from .vision.capture import FolderCapture
        FolderCapture(Path(cfg.vision.camera))  # an unreadable image fails here, not after the kernels compile
    # Cheap checks of what the flight would find wrong only after the kernels warmed: one line.
    if args.out is not None:
        from .plot import require_plots
        require_plots("--out's figures")
    from .node.link import parse_connection
    parse_connection(cfg.node.connection)
    run.signing_key(cfg)
    if args.mission is not None:
        mission = load_mission(args.mission)
    else:
        m = Mission()
        mission = replace(m, **{k: v for k, v in dict(
            trajectory=args.trajectory, radius_m=args.radius_m, pitch_m=args.pitch_m, omega_rad_s=args.omega_rad_s,
            altitude_m=args.altitude_m, duration_s=args.duration_s).items() if v is not None})
    log_path = args.log or run.default_log_path(cfg)
    controller = cfg.control.controller
    if args.http:
        if cfg.node.pose != "aruco":
            raise UserError("--http shows the camera's markers and pose: fly with --pose aruco (and --map)")
        from .vision import page
        page_srv = page.start(args.http)
        log.info("camera page: %s", page_srv.url)
        try:
            return _fly(args, cfg, mission, log_path, controller)
        finally:
            page.stop(page_srv)
    return _fly(args, cfg, mission, log_path, controller)


def _fly(args, cfg, mission, log_path, controller) -> int:
    from dataclasses import replace

    from .node import run

    if args.sitl and args.sim_clock is not None:
        raise UserError("--sim-clock is for a simulator started by hand; --sitl runs on its simulator's clock already")
    if args.sitl and cfg.node.pose == "aruco" and args.estimator is None and args.sitl_scenario is None:
        # A Clover flies its marker map the Clover's way: it takes off on PX4's own estimate (optical
        # flow and rangefinder; no marker is in view from its legs) and the camera takes over in
        # the air. EKF2 on vision alone has no position on the ground, so nothing would arm.
        args.estimator = "optical-flow"
    if args.sitl:
        if args.speed != "max":
            try:
                speed = float(args.speed)
                assert speed > 0
            except (ValueError, AssertionError):
                raise UserError(f"--speed takes a positive number or 'max', got {args.speed!r}")
        from sitl.scenario import VISION_FEED_HZ, load_scenario
        from sitl.estimator import MODELS, low_altitude_note
        sc0 = load_scenario(args.sitl_scenario)
        est_cfg = MODELS[args.estimator] if args.estimator else sc0.estimator
        est, af = est_cfg.model, args.airframe or sc0.airframe
        log.info("simulated PX4: %s estimate, %s airframe, node on --pose %s%s", est, af, cfg.node.pose,
                 "" if (est, af) == ("truth", "clover4") else " (the clean simulator: --estimator truth --airframe clover4)")
        note = low_altitude_note(est_cfg, mission.altitude_m)
        if note:
            log.warning("%s", note)
        # EKF2 on vision alone has a position only while vision feeds it: without the node's camera,
        # an external vision system stands in (motion capture: the truth at 30 Hz, 5 mm noise).
        feed_hz = VISION_FEED_HZ if est == "vision" and cfg.node.pose != "aruco" else 0.0
        if feed_hz:
            log.info("simulated PX4 on vision: fed the truth at %g Hz as motion capture would", feed_hz)
        if args.speed == "max":
            sc = sc0
            if args.paper_disturbance:
                sc = replace(sc, disturbance=replace(sc.disturbance, sinusoid_amplitude_mps2=(0.6, 0.4, 0.2)))
            if args.estimator:
                sc = replace(sc, estimator=est_cfg)
            if args.airframe:
                sc = replace(sc, airframe=args.airframe)
            if feed_hz:
                sc = replace(sc, vision_feed_hz=feed_hz)
            warm_kernels(cfg, [controller], sitl=True, camera=cfg.node.pose == "aruco")
            result = run.lockstep(cfg, mission, log_path, controller, args.quiet, sc)
        else:
            extra = [a for k, v in (("--estimator", args.estimator), ("--airframe", args.airframe),
                                    ("--vision-feed-hz", f"{feed_hz:g}" if feed_hz else None)) if v
                     for a in (k, v)]
            from sitl.vehicle import load_airframe
            from .config import with_airframe_drag
            cfg = with_airframe_drag(cfg, load_airframe(af))  # as lockstep does: the simulated airframe's drag
            # The simulator's kernels too, into the cache it loads them from: compiled in its own
            # process at start, on an empty cache they kept its first heartbeat past the node's wait.
            warm_kernels(cfg, [controller], sitl=True, camera=cfg.node.pose == "aruco")
            result = run.dry_run(cfg, mission, log_path, controller, args.quiet, args.sitl_scenario, speed,
                                 args.paper_disturbance, sitl_args=extra)
    else:
        if cfg.node.pose == "sitl":
            raise UserError("--pose sitl reads the simulator's ground truth: use it with --sitl")
        from .clock import MonotonicClock, SimClock
        if args.sim_clock is None:
            clock = MonotonicClock()
        else:
            try:
                clock = SimClock(args.sim_clock)
            except OSError as exc:
                raise UserError(f"--sim-clock: cannot listen on UDP port {args.sim_clock} ({exc.strerror}); "
                                f"give the port the simulator's --clock-port sends to")
        try:
            warm_kernels(cfg, [controller])
            result = run.fly(cfg, mission, clock, log_path, controller, args.quiet)
        finally:
            if args.sim_clock is not None:
                clock.close()
    figs = []
    if args.out is not None:
        from .plot import plot_log
        figs = plot_log(result.log_path, args.out)
    # --quiet silences the live status; the summary is the command's result, so it always prints.
    for line in run.summary_lines(result, controller):
        print(line)
    if figs:
        print(f"figures: {args.out}/")
    return result.exit_code


def _add_plot(sub):
    p = sub.add_parser("design", help="identify the inner loop and the position noise from a flight log; "
                                      "design the super-twisting lead and gains for them")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--log", help="a flight log CSV (clover-stsmc fly's)")
    src.add_argument("--ulog", help="PX4's own log of a flight (.ulg, or .ulg.xz): the inner loop, the estimator's "
                                    "noise and, with the simulator's ground truth, its errors")
    p.add_argument("--config", default=None, help="the configuration the flight flew with (default: the defaults)")
    p.add_argument("--u-std-max", type=bounded(float, 0.01, 10), default=0.5,
                   help="bound on the predicted oscillation of u per horizontal axis, m/s^2 (default 0.5)")
    p.set_defaults(func=_cmd_design)

    p = sub.add_parser("plot", help="draw the paper-style figures of a flight log, or the figures of PX4's ULog")
    p.add_argument("log", type=Path, help="a flight log CSV, or PX4's .ulg / .ulg.xz")
    p.add_argument("--out", type=Path, default=None, help="folder for the figures (default: beside the log)")
    p.set_defaults(func=_cmd_plot)


def _cmd_design(args) -> int:
    from .design_log import main, main_ulog

    if args.ulog:
        return main_ulog(args.ulog, args.config, args.u_std_max)
    return main(args.log, args.config, args.u_std_max)


def _cmd_plot(args) -> int:
    from .plot import plot_log, require_plots
    require_plots()
    out = args.out or args.log.with_name(args.log.name.removesuffix(".xz")).with_suffix("")
    figs = plot_log(args.log, out)
    print(f"figures: {', '.join(str(f) for f in figs)}")
    return 0


def _add_map(sub):
    p = sub.add_parser("map", help="marker maps: generate, convert, check, render")
    ms = p.add_subparsers(dest="map_cmd", required=True, metavar="{generate,convert,check,render}")
    g = ms.add_parser("generate", help="a grid map, like the Clover's genmap")
    g.add_argument("--rows", type=int, required=True)
    g.add_argument("--cols", type=int, required=True)
    g.add_argument("--length-m", type=float, default=0.33, help="marker side (black square)")
    g.add_argument("--spacing-m", type=float, default=1.0, help="centre-to-centre distance along x")
    g.add_argument("--spacing-y-m", type=float, default=None, help="along y (default: --spacing-m)")
    g.add_argument("--first-id", type=int, default=0)
    g.add_argument("--origin-m", default="0,0", help="X,Y of the bottom-left marker's centre")
    g.add_argument("--first", choices=["top-left", "bottom-left"], default="top-left",
                   help="where the first id goes (genmap's default: top-left)")
    g.add_argument("--dictionary", default="DICT_4X4_250")
    g.add_argument("--out", required=True, type=Path, help=".yaml, or .txt for the Clover's format")
    c = ms.add_parser("convert", help="between the Clover's .txt and our .yaml")
    c.add_argument("src")
    c.add_argument("out", type=Path)
    c.add_argument("--dictionary", default=None, help="for a .txt source (default DICT_4X4_250)")
    k = ms.add_parser("check", help="validate a map and describe it")
    k.add_argument("src")
    k.add_argument("--dictionary", default=None, help="for a .txt map (default DICT_4X4_250)")
    r = ms.add_parser("render", help="a printable image/PDF at true scale, and a labelled top view")
    r.add_argument("src")
    r.add_argument("--out", type=Path, required=True, help="printable .png or .pdf")
    r.add_argument("--dpi", type=float, default=150.0)
    r.add_argument("--top-view", type=Path, default=None, help="also write a labelled top view (.png)")
    r.add_argument("--dictionary", default=None, help="for a .txt map (default DICT_4X4_250)")
    p.set_defaults(func=_cmd_map)


def _positive(name: str, v: float):
    if not (v > 0 and v < 1e4):
        raise UserError(f"{name} must be a positive length in metres, got {v:g}")


def _cmd_map(args) -> int:
    from .vision import maps as M

    if args.map_cmd == "generate":
        _positive("--length-m", args.length_m)
        _positive("--spacing-m", args.spacing_m)
        if args.spacing_y_m is not None:
            _positive("--spacing-y-m", args.spacing_y_m)
        if not (1 <= args.rows <= 1000 and 1 <= args.cols <= 1000):
            raise UserError("--rows and --cols take 1..1000")
        if args.first_id < 0:
            raise UserError("--first-id must be >= 0")
        try:
            ox, oy = (float(v) for v in args.origin_m.split(","))
        except ValueError:
            raise UserError(f"--origin-m takes X,Y in metres, got {args.origin_m!r}")
        M._dictionary(args.dictionary, "--dictionary")
        m = M.generate_grid(args.rows, args.cols, args.length_m, args.spacing_m, args.spacing_y_m, args.first_id,
                            (ox, oy), args.first, args.dictionary)
        M.save_map(m, args.out)
        print(f"{args.out}: {len(m.markers)} markers, ids {m.markers[0].id}..{m.markers[-1].id}, {m.dictionary}")
    elif args.map_cmd == "convert":
        m = M.load_map(args.src, args.dictionary)
        M.save_map(m, args.out)
        print(f"{args.out}: {len(m.markers)} markers")
    elif args.map_cmd == "check":
        m = M.load_map(args.src, args.dictionary)
        lo, hi = m.bounds_m()
        print(f"{args.src}: {len(m.markers)} markers, {m.dictionary}, ids {min(m.ids)}..{max(m.ids)}, "
              f"x {lo[0]:.2f}..{hi[0]:.2f} m, y {lo[1]:.2f}..{hi[1]:.2f} m")
    else:
        from .plot import require_plots
        from .vision.render_map import render_printable, render_top_view

        require_plots("map render")

        if not 10 <= args.dpi <= 1200:
            raise UserError(f"--dpi takes 10..1200, got {args.dpi:g}")
        m = M.load_map(args.src, args.dictionary)
        w, h = render_printable(m, args.out, args.dpi)
        print(f"{args.out}: {w}x{h} px at {args.dpi:g} dpi ({w / args.dpi * 0.0254:.2f} x {h / args.dpi * 0.0254:.2f} m)")
        if args.top_view:
            render_top_view(m, args.top_view)
            print(f"{args.top_view}: top view")
    return 0


def _add_calibrate(sub):
    p = sub.add_parser("calibrate", help="camera intrinsics from ChArUco board images -> camera_info YAML")
    p.add_argument("images", help="folder of board images")
    p.add_argument("--out", type=Path, required=True, help="camera_info YAML to write")
    # Defaults: OpenCV's tutorial ChArUco board (calibrate_camera_charuco -w=5 -h=7 -sl=0.04 -ml=0.02 -d=10).
    p.add_argument("--squares-x", type=int, default=5,
                   help="chessboard squares across the board, left to right (default 5, OpenCV's tutorial board)")
    p.add_argument("--squares-y", type=int, default=7, help="chessboard squares down the board (default 7)")
    p.add_argument("--square-m", type=float, default=0.04,
                   help="side of one chessboard square as printed, metres (default 0.04); measure the print")
    p.add_argument("--marker-m", type=float, default=0.02,
                   help="side of the ArUco marker inside a white square, metres (default 0.02)")
    p.add_argument("--dictionary", default="DICT_6X6_250",
                   help="ArUco dictionary the board's markers are printed in (default DICT_6X6_250)")
    p.add_argument("--model", choices=["plumb_bob", "rational_polynomial", "equidistant"], default="plumb_bob",
                   help="distortion model: plumb_bob (5 coefficients, most lenses), rational_polynomial (8, wide "
                        "angle, needs views reaching the corners), equidistant (fisheye)")
    p.set_defaults(func=_cmd_calibrate)


def _cmd_calibrate(args) -> int:
    from .vision.calibrate import BoardSpec, calibrate, load_folder
    from .vision.camera import save_camera_info
    from .vision.maps import _dictionary

    _positive("--square-m", args.square_m)
    _positive("--marker-m", args.marker_m)
    if args.marker_m >= args.square_m:
        raise UserError("--marker-m must be smaller than --square-m")
    if not (3 <= args.squares_x <= 100 and 3 <= args.squares_y <= 100):
        raise UserError("--squares-x and --squares-y take 3..100")
    _dictionary(args.dictionary, "--dictionary")
    spec = BoardSpec(args.squares_x, args.squares_y, args.square_m, args.marker_m, args.dictionary)
    names, images = load_folder(args.images)
    res = calibrate(images, spec, args.model, names=names)
    save_camera_info(res.camera, args.out)
    first, *rest = [ln for ln in res.lines() if not ln.startswith("left out: ")]  # the warnings name those
    print(f"{args.out}: {first}")
    for line in rest:
        print(line)
    for w in res.warnings:  # written all the same: the user decides, told why
        print(f"clover-stsmc: warning: {w}", file=sys.stderr)
    return 0


def _add_campaign(sub):
    p = sub.add_parser("campaign", help="many simulated flights: summary, figures, robustness, gain tuning")
    p.add_argument("file", type=Path, help="campaign YAML")
    p.add_argument("--out", type=Path, default=None, help="results folder (default: beside the file)")
    p.add_argument("--backend", choices=["local", "ray"], default="local")
    p.add_argument("--workers", type=bounded(int, 1, 1024), default=None, help="local processes (default: all cores)")
    p.add_argument("--ray-address", default=None, help="Ray cluster address (default: a local Ray)")
    p.add_argument("--tune", action="store_true", help="write the best gains (p95 under the oscillation bounds)")
    p.add_argument("--tv-max", type=float, default=None, help="--tune: chattering bound, total variation per s")
    p.add_argument("--tilt-p95-max", type=float, default=None,
                   help="--tune: bound on the tilt setpoint's p95, deg (median over the flights)")
    p.add_argument("--peak-ratio-max", type=float, default=None,
                   help="--tune: bound on u's strongest 0.5-3 Hz line over the band's median level")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=_cmd_campaign)


def _cmd_campaign(args) -> int:
    from .campaign.figures import plot_all
    from .campaign.run import read_results, run_campaign, summary, summary_table, tune, tuned_config_text
    from .campaign.spec import load_campaign

    from .plot import require_plots
    require_plots("the campaign's figures")
    c = load_campaign(args.file)
    out = args.out or args.file.with_suffix("")
    total = sum(t[4] - t[3] for t in c.tasks())
    from .progress import bar as progress_bar
    bar = progress_bar(total, "flights", "flight", disable=args.quiet, smoothing=0.1)
    from .campaign.run import done_tasks
    done = done_tasks(out / "flights.csv", c)
    bar.update(sum(t[4] - t[3] for t in c.tasks() if t[0] in done))
    try:
        path = run_campaign(c, out, args.backend, args.workers, args.ray_address, progress=bar.update)
    finally:
        bar.close()
    res = read_results(path)
    rows = summary(res)
    text = summary_table(rows)
    (out / "summary.txt").write_text(text + "\n")
    figs = plot_all(res, out, c.map_axes)
    print(text)
    print(f"results: {path}; summary: {out / 'summary.txt'}; figures: {', '.join(f.name for f in figs)}")
    if args.tune:
        tv_max = args.tv_max if args.tv_max is not None else c.tv_max_per_s
        tilt_max = args.tilt_p95_max if args.tilt_p95_max is not None else c.tilt_p95_max_deg
        peak_max = args.peak_ratio_max if args.peak_ratio_max is not None else c.peak_ratio_max
        best = tune(rows, tv_max, tilt_max, peak_max, res=res)
        if best is None:
            raise UserError(f"--tune: no STSMC gain point flies every flight with TV <= {tv_max:g}/s, tilt-setpoint "
                            f"p95 <= {tilt_max:g} deg and 0.5-3 Hz peak <= {peak_max:g}x; raise --tv-max, "
                            f"--tilt-p95-max or --peak-ratio-max, or widen the grid")
        cfg_path = out / "tuned.yaml"
        cfg_path.write_text(tuned_config_text(best, c))
        print(f"tuned: {cfg_path} (p95 {best['p95_cm']:.2f} cm at TV {best['median_tv']:.1f}/s, tilt p95 "
              f"{best['tilt_p95_deg']:.1f} deg, peak {best['peak_ratio']:.1f}x); "
              f"fly it with --config {cfg_path}")
        if best.get("tied_with") is not None:
            lo = best["tied_with"]
            g = ", ".join(f"{k}={v:g}" for k, v in lo["gains"].items())
            print(f"  the calmest within one standard error of the best p95: {g} had "
                  f"{lo.get('p95_given_cm', lo['p95_cm']):.2f} cm on the position given against "
                  f"{best.get('p95_given_cm', best['p95_cm']):.2f} (paired bootstrap SE {best['tie_se_cm']:.2f} cm) "
                  f"at {lo['tilt_p95_deg']:.1f} deg of tilt against {best['tilt_p95_deg']:.1f}")
    return 0


def _add_signing(sub):
    p = sub.add_parser("signing-key", help="make a MAVLink 2 signing key file (mode 600)")
    p.add_argument("action", choices=["new"])
    p.add_argument("path", type=Path)
    p.set_defaults(func=_cmd_signing)


def _cmd_signing(args) -> int:
    from .signing import new_key

    new_key(args.path)
    print(f"{args.path}: new 32-byte key, mode 600. Give the same file to the node (--signing-key) and the "
          f"same key to the autopilot (or to `clover-stsmc sitl --signing-key`).")
    return 0


def _add_selfcheck(sub):
    p = sub.add_parser("selfcheck", help="is this vehicle ready? PX4, camera, map and this computer, OK/WARN/FAIL",
                       description="Checks PX4's parameters and telemetry, the camera and map, and this computer for "
                                   "the node, like the Clover's selfcheck.py. Exit 1 on any FAIL (WARN alone: 0).")
    p.add_argument("--config", type=Path, default=None, help="configuration YAML (as for fly)")
    p.add_argument("--connection", default=None, help="as for fly (default udpin:127.0.0.1:14540)")
    p.add_argument("--signing-key", default=None, help="MAVLink 2 signing key file")
    p.add_argument("--camera", default=None, help="check this camera: /dev/video0, gst:..., a folder, sitl:HOST:PORT")
    p.add_argument("--camera-info", default=None, help="its ROS camera_info YAML (default: the Clover 4.2 camera)")
    p.add_argument("--map", default=None, help="marker map (.yaml, Clover .txt, or shipped: map, cmit)")
    p.add_argument("--listen-s", type=bounded(float, 0.5, 60), default=3.0, help="how long to listen to PX4 (default 3)")
    p.set_defaults(func=_cmd_selfcheck)


def _cmd_selfcheck(args) -> int:
    from .selfcheck import main

    return main(args)


def _sitl_estimator(args):
    """The estimator a dry run's simulated PX4 publishes: --estimator, else the scenario's."""
    if args.estimator:
        from sitl.estimator import MODELS
        if args.estimator not in MODELS:
            raise UserError(f"--estimator takes one of {', '.join(MODELS)}, got {args.estimator!r}")
        return args.estimator
    from sitl.scenario import load_scenario
    return load_scenario(args.sitl_scenario).estimator.model  # none given: the dirty default, px4-sih


def _add_warm_up(sub):
    p = sub.add_parser("warm-up", help="compile and cache the flight kernels now (after an install, before a flight)",
                       description="Compile every kernel the node's control loop calls, for both controllers, "
                                   "and those of the simulated PX4 and its camera that `fly --sitl` starts, into "
                                   "the cache (~/.cache/clover-stsmc/numba), so the first `fly` or `fly --sitl` "
                                   "starts at once. A reinstall of the same version keeps the cache.")
    p.add_argument("--config", type=Path, default=None, help="configuration YAML (control: section)")
    p.add_argument("--node-only", action="store_true",
                   help="only the node's kernels, not the simulator's (a vehicle that never flies a dry run)")
    p.add_argument("--sitl", action="store_true", help=argparse.SUPPRESS)  # the default now; old scripts pass it
    p.set_defaults(func=_cmd_warm_up)


def _cmd_warm_up(args) -> int:
    from . import _jit
    from .config import load_config

    cfg = load_config(args.config)
    sim = not args.node_only
    # hint=False: the line said at the first compile must not tell the user to run this very command.
    secs, compiled, loaded = warm_kernels(cfg, ["stsmc", "pid"], sitl=sim, camera=sim, hint=False)
    print(f"warm-up: {compiled} kernel versions compiled, {loaded} loaded from the cache, in {secs:.1f} s; "
          f"cache: {_jit.cache_folder() or 'numba default'}")
    return 0


def _add_vision(sub):
    p = sub.add_parser("vision", help="the live camera page: markers, map axes, pose, sigma and rate, in a browser",
                       description="Frames from the camera through the pose estimator, as `fly --pose aruco` sees "
                                   "them; with --http an MJPEG page (/), /pose.json and /frame.jpg; without, a line "
                                   "a second. --once IMAGE prints one image's pose as JSON (exit 0 with a pose, 1 "
                                   "without and why).")
    p.add_argument("--camera", default=None, help="/dev/video0, gst:PIPELINE, video file, image folder, sitl:HOST:PORT")
    p.add_argument("--map", default=None, help="marker map (.yaml, Clover .txt, or shipped: map, cmit)")
    p.add_argument("--dictionary", default=None, help="for a Clover .txt map (default DICT_4X4_250)")
    p.add_argument("--camera-info", default=None, help="ROS camera_info YAML (default: the Clover 4.2 camera)")
    p.add_argument("--config", type=Path, default=None, help="configuration YAML (its vision: section)")
    p.add_argument("--http", default=None, metavar="HOST:PORT",
                   help="serve the page here: 0.0.0.0:8080 for every interface, 127.0.0.1:8080 for an ssh tunnel")
    p.add_argument("--once", default=None, metavar="IMAGE", help="print the pose of this image as JSON and exit")
    p.add_argument("--duration-s", type=bounded(float, 0, 1e6, lo_open=True), default=None,
                   help="stop after this long (default: until Ctrl-C)")
    p.add_argument("--quiet", action="store_true", help="no line a second on stdout")
    p.set_defaults(func=_cmd_vision)


def _cmd_vision(args) -> int:
    from dataclasses import replace

    from .config import load_config
    from .vision import page

    cfg = load_config(args.config)
    vc = replace(cfg.vision, **{k: v for k, v in dict(map=args.map, dictionary=args.dictionary, camera=args.camera,
                                                      camera_info=args.camera_info).items() if v is not None})
    if vc.map is None:
        raise UserError("vision needs a marker map: --map aruco.yaml (or a Clover map.txt, or 'cmit')")
    if args.once is not None:
        return page.once(vc, args.once)
    if vc.camera is None:
        raise UserError("vision needs a camera: --camera /dev/video0 (or gst:..., a folder, a video file, "
                        "sitl:HOST:PORT), or --once IMAGE")
    if args.http:
        page.parse_address(args.http)  # a bad address before the camera opens
    return page.run(vc, args.http, args.duration_s, args.quiet)


def _add_sitl(sub):
    # Listed for --help; main() forwards `sitl ...` whole, since argparse cannot pass options through.
    sub.add_parser("sitl", help="run the simulated PX4 autopilot (same as python -m sitl)", add_help=False)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="clover-stsmc", description=__doc__)
    from . import __version__
    parser.add_argument("--version", action="version", version=f"clover-stsmc {__version__}")
    lv = parser.add_mutually_exclusive_group()
    lv.add_argument("--log-level", choices=LEVELS, default=os.environ.get("CLOVER_STSMC_LOG_LEVEL", "info"),
                    help="what the node and the simulator log to stderr (default info, or $CLOVER_STSMC_LOG_LEVEL); "
                         "under systemd each line carries its level for journald")
    lv.add_argument("-v", "--verbose", dest="log_level", action="store_const", const="debug", help="--log-level debug")
    lv.add_argument("-q", dest="log_level", action="store_const", const="warning", help="--log-level warning")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    _add_sim(sub)
    _add_fly(sub)
    _add_plot(sub)
    _add_map(sub)
    _add_calibrate(sub)
    _add_signing(sub)
    _add_campaign(sub)
    _add_selfcheck(sub)
    _add_warm_up(sub)
    _add_vision(sub)
    _add_sitl(sub)
    return parser


def main(argv=None) -> int:
    from . import _jit

    _jit.configure()  # the numba cache folder and LLVM's options: the entry point's call, not an import's
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] == "sitl":
        from sitl.__main__ import main as sitl_main
        return sitl_main(argv[1:], "clover-stsmc sitl")
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.log_level not in LEVELS:
        parser.error(f"$CLOVER_STSMC_LOG_LEVEL: expected one of {', '.join(LEVELS)}, got {args.log_level!r}")
    # -v is for what the node and the simulator say. The root logger stays at info so libraries'
    # debug stays quiet: numba's compiler alone wrote every bytecode it read (143,499 lines in
    # a dry run's first compile), and numba stays at WARNING whatever the level.
    setup_logging("info" if args.log_level == "debug" else args.log_level)
    for name in ("clover_stsmc", "sitl"):
        logging.getLogger(name).setLevel(logging.DEBUG if args.log_level == "debug" else logging.NOTSET)
    logging.getLogger("numba").setLevel(logging.WARNING)
    try:
        return int(args.func(args) or 0)
    except UserError as exc:
        print(f"clover-stsmc: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("clover-stsmc: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
