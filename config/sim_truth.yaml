# Hidden truth of the simulated UR3 cell: what the health monitor has to find.
# Joint errors are Chebyshev series in the joint angle, normalised over joint_range_deg
# (coefficients [T0, T1, T2] in m for dx dy dz and rad for ex ey ez; E_j = exp(xi_j^) after A_j).
format: robot_phm.sim_truth
version: 1
order: 2
joint_range_deg: [[-360, 360], [-360, 360], [-360, 360], [-360, 360], [-360, 360], [-360, 360]]
random_errors: {seed: 3, scale: 0.5}   # small errors of realistic size on every joint
joint_errors:                           # a worn joint 2 (shoulder lift) on top of them
  joint2:
    ez: [0.0, 6.0e-4, -3.0e-4]
    dx: [0.0, 6.0e-5, 0.0]
    ex: [0.0, 1.5e-4, 0.0]
wear_per_1000h:                         # and it keeps wearing
  joint2:
    ez: [0.0, 1.0e-4, -5.0e-5]
operating_hours: {start: 20000, per_sim_second: 0.5}
encoder_noise_rad: 2.0e-5
backlash_rad: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
camera_offset: [0.004, -0.003, 0.006, 0.004, -0.003, 0.002]   # true rig pose vs the cell file
target_offset: [0.0005, -0.0008, 0.001, 0.003, 0.002, -0.004] # true plate mount vs nominal
thermal:                                # the arm warms (sim/thermal.py): the errors above hold
  reference_c: 20.0                     # with every joint at 20 degC
  time_constant_s: [2700, 2700, 2400, 1800, 1500, 1500]
  rise_k: [10, 18, 15, 10, 8, 8]        # above the room at full duty (its share of max speed)
  holding_k: [1, 4, 3, 1, 0.5, 0.5]     # powered, holding against gravity
  expansion_per_k: [23.4e-6, 22.7e-6, 23.2e-6, 23.6e-6, 22.4e-6, 23.0e-6]   # each link's
  zero_offset_rad_per_k: [1.0e-6, -1.5e-6, 0.8e-6, 0.5e-6, -0.7e-6, 0.3e-6]
  ambient_c: 20.0
  ambient_swing_k: 3.0                  # the room over the day, warmest at ambient_peak_hour
  ambient_peak_hour: 15.0
  start_hour: 6.0                       # simulated time 0: the arm cold at 06:00
  time_scale: 1.0                       # thermal seconds per simulated second
  sensor_noise_k: 0.05
