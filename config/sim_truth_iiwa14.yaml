# Hidden truth of the simulated 7-joint cell (kuka_iiwa14_cell.yaml): what the health monitor has
# to find. Joint errors are Chebyshev series in the joint angle over joint_range_deg (default: the
# arm's limits); coefficients [T0, T1, T2] in m for dx dy dz and rad for ex ey ez, E_j after A_j.
format: robot_phm.sim_truth
version: 1
order: 2
random_errors: {seed: 5, scale: 0.5}    # small errors of realistic size on every joint
joint_errors:                           # a worn joint 4 (the elbow) on top of them
  joint4:
    ez: [0.0, 6.0e-4, -3.0e-4]
    dx: [0.0, 6.0e-5, 0.0]
    ex: [0.0, 1.5e-4, 0.0]
operating_hours: {start: 20000, per_sim_second: 0.0}
encoder_noise_rad: 2.0e-5
camera_offset: [0.004, -0.003, 0.006, 0.004, -0.003, 0.002]   # true rig pose vs the cell file
target_offset: [0.0005, -0.0008, 0.001, 0.003, 0.002, -0.004] # true plate mount vs nominal
