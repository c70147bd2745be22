# The real world's spread, on the simulated PX4 SIH quad.
#   clover-stsmc campaign scripts/campaigns/real_world.yaml --tune
# The default helix (r 1 m, b 0.1 m/rad, w 0.5 rad/s, 30 s) flown 10 m up rather than 2 m: the
# estimator's vertical error at twice SIH's figures is 1.6 m std, which at 2 m puts a vehicle that
# follows its estimate on the floor whatever its controller (the estimate is common to all).
trajectory: {kind: helix, radius_m: 1.0, pitch_m: 0.1, omega_rad_s: 0.5, altitude_m: 10.0}
duration_s: 30
airframe: sih
controllers: [stsmc, pid]     # pid: PX4's own position controller, the baseline
flights: 1000                 # the same 1,000 drawn flights for every gain point
batch: 500
seed: 2027
draw:
  inner_t63_s: {uniform: [0.12, 0.30]}      # the attitude step's t63 (PX4 SIH: 0.19-0.20 s)
  inner_overshoot: {uniform: [0.0, 0.15]}   # and its overshoot (PX4 SIH: 8-10 %)
  estimator_scale: {uniform: [0.0, 2.0]}    # times PX4 SIH's EKF2 error: clean to twice (slow, white, delay)
  link_delay_s: {uniform: [0.0, 0.06]}      # each way: pose and attitude to the node, setpoints back
  wind_mps: {uniform: [0.0, 3.0]}           # mean, horizontal, a random direction per flight
  wind_gust_std_mps: {uniform: [0.0, 1.0]}  # Dryden-like gusts, per horizontal axis
  wind_gust_std_z_mps: {uniform: [0.0, 0.5]}
  wind_gust_tau_s: {uniform: [1.0, 3.0]}
  pose_rate_hz: 50                          # LOCAL_POSITION_NED
  mass_scale: {uniform: [0.9, 1.15]}
  hover_error: {uniform: [-0.1, 0.1]}       # MPC_THR_HOVER this far off
  loop_rate_hz: 100
# Around the shipped defaults (C 0.5 on x, y; lead 0.15 s; beta 2; L 2; c1 1.5 on x, y): C, lead_s and
# beta on x and y only, z keeps the configuration's.
gains: {C: [0.25, 0.5, 1.0], lead_s: [0.0, 0.15], beta: [0.0, 2.0], L: [2.0], c1: [1.5]}
tv_max_per_s: 25
tilt_p95_max_deg: 25
peak_ratio_max: 55               # the PID's own median line here is 63-65x; 40 left --tune no point (docs/campaigns.md)
map: [estimator_scale, link_delay_s]
