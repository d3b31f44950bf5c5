# Default stereo rig: two 1280x1024 mono cameras, f = 1800 px, 300 mm baseline, toed in to meet
# about 1 m in front of them. OpenCV conventions: optical frames x right, y down, z forward;
# right_from_left maps left-frame points into the right frame (cv2.stereoCalibrate's R, T).
format: robot_phm.stereo_rig
version: 1
cameras:
  left:
    image_size: [1280, 1024]
    camera_matrix: [[1800.0, 0.0, 639.5], [0.0, 1800.0, 511.5], [0.0, 0.0, 1.0]]
    dist_coeffs: [-0.08, 0.05, 0.0, 0.0, 0.0]
  right:
    image_size: [1280, 1024]
    camera_matrix: [[1800.0, 0.0, 639.5], [0.0, 1800.0, 511.5], [0.0, 0.0, 1.0]]
    dist_coeffs: [-0.08, 0.05, 0.0, 0.0, 0.0]
right_from_left:
  rotation:
    - [0.951451126, -0.094339178, 0.292986134]
    - [0.094339178, 0.995439353, 0.014163855]
    - [-0.292986134, 0.014163855, 0.956011773]
  position: [-0.296336465, -0.014325820, 0.044491237]
