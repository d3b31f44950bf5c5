# Hidden truth of the second simulated cell of config/fleet_sim_graph.yaml (cell_b): another
# UR3, its wear in joint 3 (elbow) instead of joint 2.
# Joint errors are Chebyshev series in the joint angle, normalised over joint_range_deg
# (coefficients [T0, T1, T2] in m for dx dy dz and rad for ex ey ez; E_j = exp(xi_j^) after A_j).
format: robot_phm.sim_truth
version: 1
order: 2
joint_range_deg: [[-360, 360], [-360, 360], [-360, 360], [-360, 360], [-360, 360], [-360, 360]]
random_errors: {seed: 11, scale: 0.5}   # small errors of realistic size on every joint
joint_errors:                           # a worn joint 3 (elbow) on top of them
  joint3:
    ez: [0.0, 9.0e-4, 3.0e-4]
    dx: [0.0, 8.0e-5, 0.0]
wear_per_1000h:                         # and it keeps wearing
  joint3:
    ez: [0.0, 1.0e-4, 5.0e-5]
operating_hours: {start: 8000, per_sim_second: 0.5}
encoder_noise_rad: 2.0e-5
backlash_rad: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
camera_offset: [0.004, -0.003, 0.006, 0.004, -0.003, 0.002]   # true rig pose vs the cell file
target_offset: [0.0005, -0.0008, 0.001, 0.003, 0.002, -0.004] # true plate mount vs nominal
