# A 7-joint arm's cell: the KUKA LBR iiwa 14 (robots/kuka_iiwa14.urdf) on a table, the same stereo
# rig on a post about 1.1 m in front of its working volume. All lengths in m, in the arm's base
# frame (the URDF's iiwa_link_0).
format: robot_phm.cell
version: 1
robot: robots/kuka_iiwa14.urdf
rig: stereo_rig.yaml
target: charuco_target.yaml
rig_pose:              # the left camera's optical centre and the point its optical axis meets
  eye: [1.30, -0.150, 0.80]
  look_at: [0.40, 0.000, 0.50]
table:
  height: 0.0          # table top, z in the base frame
  clearance: 0.02
obstacles:
  - name: camera_bar
    centre: [1.35, 0.0, 0.80]
    size: [0.08, 0.45, 0.08]
  - name: camera_post
    centre: [1.35, 0.0, 0.38]
    size: [0.06, 0.06, 0.76]
visibility:
  max_view_angle_deg: 50
  image_margin_px: 30
  max_distance_m: 1.5         # the board is still found at 1.5 m (bench stereo), not at 1.7
