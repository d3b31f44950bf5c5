# The default UR3 cell: robot on a table, stereo rig on a post about 1 m in front of the
# working volume, looking back at the robot. All lengths in m, in the robot's base frame.
format: robot_phm.cell
version: 1
robot: ur3
rig: stereo_rig.yaml
target: charuco_target.yaml
rig_pose:              # the left camera's optical centre and the point its optical axis meets
  eye: [1.071, -0.150, 0.530]
  look_at: [0.120, 0.000, 0.220]
table:
  height: 0.0          # table top, z in the base frame
  clearance: 0.02      # links and target keep this far from the table and obstacles
obstacles:             # axis-aligned boxes: the camera bar and its post
  - name: camera_bar
    centre: [1.121, 0.0, 0.530]      # behind the cameras
    size: [0.08, 0.45, 0.08]
  - name: camera_post
    centre: [1.121, 0.0, 0.245]
    size: [0.06, 0.06, 0.490]
visibility:
  max_view_angle_deg: 50     # target normal within this angle of the line to each camera
  image_margin_px: 30        # the board's outline stays this far inside both images
