# Plan settings of the 7-joint cell (robot-phm plan --robot kuka_iiwa14.urdf --config THIS): the
# iiwa reaches 0.8 m from its shoulder, so the shell is wider than the UR3 default's.
format: robot_phm.plan_settings
shell_inner: 0.2
shell_outer: 0.75
grid_spacing: 0.1
