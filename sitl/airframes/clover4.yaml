# COEX Clover 4.2 with Raspberry Pi 4, camera and a 4S 2200 mAh pack.
# Estimates, not measurements (see README, "The simulated vehicle"):
#  - mass: the Clover 4.2 kit flies at about 0.95-1.1 kg with the Pi and camera;
#  - arm: motor-to-centre distance of the ~250 mm (diagonal) Clover 4 frame;
#  - inertia: point masses (motors + ESCs ~4 x 45 g at the arm tips) plus a
#    0.7 kg central box of ~0.12 x 0.12 x 0.08 m;
#  - thrust: 2212/2306-class motors with 5" props, ~6 N each at full throttle,
#    giving a hover throttle near PX4 SIH's 0.49;
#  - thrust curve: THR_MDL_FAC-style rel_thrust = k x^2 + (1 - k) x with k = 0.3.
name: clover4
mass_kg: 1.0
arm_length_m: 0.125
inertia_kg_m2: [0.0065, 0.0065, 0.0110]
max_thrust_per_rotor_n: 6.0
thrust_curve_factor: 0.3
yaw_moment_per_thrust_m: 0.016
motor_time_constant_s: 0.03
drag_linear_n_s_per_m: 0.10
drag_quadratic_n_s2_per_m2: 0.05
battery_cells: 4
battery_capacity_mah: 2200
hover_current_a: 9.0
