# The target: a 7 x 7 ChArUco plate (20 mm squares, 14 mm 4x4 markers, 36 inner corners) on the
# flange. The target frame is OpenCV's board frame (origin at the outer corner, z into the board);
# this offset puts the board's centre on the flange axis 30 mm out, printed face looking along the
# flange's z.
format: robot_phm.charuco_target
version: 1
board:
  squares_x: 7
  squares_y: 7
  square_length: 0.02
  marker_length: 0.014
  dictionary: DICT_4X4_50
plate:
  thickness: 0.006
  margin: 0.01
flange_from_target:
  position: [-0.07, 0.07, 0.03]
  quaternion_xyzw: [1.0, 0.0, 0.0, 0.0]
