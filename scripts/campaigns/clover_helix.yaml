# 1,000 flights of the Clover helix: the paper's disturbance (scaled 0.5-1.5x, random phase and a
# rate around 1 rad/s), gusts, vision-grade position noise and latency, mass and hover-throttle
# errors, two loop rates; STSMC over a gain grid against PX4's PID.
trajectory: {kind: helix, radius_m: 1.0, pitch_m: 0.1, omega_rad_s: 0.5, altitude_m: 2.0}
duration_s: 30
controllers: [stsmc, pid]
flights: 1000
batch: 250
seed: 2026
draw:
  disturbance_scale: {uniform: [0.5, 1.5]}
  disturbance_omega_rad_s: {uniform: [0.5, 1.5]}
  gust_std_mps2: {uniform: [0.0, 0.3]}
  gust_tau_s: {uniform: [0.5, 2.0]}
  noise_m: {uniform: [0.0005, 0.003]}        # ArUco at 1-2 m: 2-7 mm p95
  latency_s: {uniform: [0.02, 0.04]}          # 40 fps camera + detection
  pose_rate_hz: {choice: [30, 40]}
  mass_scale: {uniform: [0.9, 1.15]}
  hover_error: {uniform: [-0.1, 0.1]}
  loop_rate_hz: {choice: [50, 100]}           # the node's loop: 100 Hz, 50 on a loaded Pi
gains: {L: [1, 2, 3], c1: [1.0, 1.5, 2.0]}
tv_max_per_s: 25
map: [noise_m, latency_s]
