"""A simulated PX4 autopilot (v1.15 semantics) over real MAVLink, flying a 6-DOF quadcopter.

Layout (peers behind small interfaces, after rotorpy):
  vehicle.py          airframe parameters (YAML per airframe)
  dynamics.py         6-DOF rigid body, motors, drag, ground contact: kernels over N vehicles
  inner_loop.py       PX4-like attitude P + rate PID + quad-X mixer: kernels over N vehicles
  disturbances.py     paper sinusoid, constant wind, Dryden gusts, mismatches
  physics.py          VehicleBatch: inner loop + dynamics stepped together, N vehicles, one code
  autopilot.py        PX4's modes, arming, offboard rules and failsafes (pure, injected time)
  mavlink_server.py   the MAVLink side: UDP, telemetry, commands, parameters, ground truth

It builds on the control core's math (rotations, PX4's position controller for
its own modes) and never imports the node.
"""
