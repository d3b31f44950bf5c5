# Parameters of the stereo camera node (robot_phm.nodes.stereo_camera), for
#   stereo_camera --ros-args --params-file config/stereo_camera.yaml
# Relative file names are taken from the working directory; leave rig_file/target_file out to use
# the shipped config/stereo_rig.yaml and config/charuco_target.yaml.
stereo_camera:
  ros__parameters:
    backend: sim              # sim | v4l2 | topics
    frame_rate: 10.0          # Hz (sim, v4l2)
    exposure_s: 0.004
    publish_images: false
    hardware_id: stereo-rig
    min_corners: 8
    max_reprojection_px: 0.5
    max_rigid_rms_m: 0.002
    max_skew_s: 0.002
    warn_detection_rate: 0.5
    corner_refinement: model  # model (X-junction fit, unbiased) | subpix (cv2.cornerSubPix)
    rig_check_z: 5.0          # WARN "rig calibration inconsistent" beyond this many sd
    rig_check_frames: 10
    input_timeout_s: 2.0
    # v4l2: left_device / right_device (index or path), or stereo_device for side by side
    # topics: left_topic, right_topic, sync_tolerance_s
