# A calibration board for `robot-phm calibrate-rig --board`: a 10 x 8 ChArUco board of 35 mm
# squares (350 x 280 mm, printed on A3 and glued flat on glass or aluminium), 26 mm 4x4 markers.
# At the working distance it fills about a third of the image, which the 140 mm measured target
# cannot: with the same 20 views it leaves about a fifth of the target's rig error (README,
# "Calibrating the rig"). Measure the printed squares and write the length you measure here:
# the rig's scale is this number's. flange_from_target is unused for a calibration board.
format: robot_phm.charuco_target
version: 1
board:
  squares_x: 10
  squares_y: 8
  square_length: 0.035
  marker_length: 0.026
  dictionary: DICT_4X4_50
plate:
  thickness: 0.004
  margin: 0.01
flange_from_target:
  position: [0.0, 0.0, 0.0]
  quaternion_xyzw: [0.0, 0.0, 0.0, 1.0]
