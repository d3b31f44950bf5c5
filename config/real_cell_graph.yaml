# A real cell, as an example to adapt: `robot-phm launch config/real_cell_graph.yaml`.
# A UR3 through ur_rtde, two USB cameras side by side (v4l2), the loop planned for this cell
# (robot-phm plan --cell my_cell.yaml --out my_loop.yaml), the estimator keeping its data in
# /var/lib/robot_phm, and the plant dashboards. Addresses and ids are placeholders.
# No credentials here: OPC UA users are PBKDF2 hashes in users_file, written with
# `robot-phm opcua-user /etc/robot_phm/opcua_users.yaml NAME`.
format: robot_phm.launch
version: 1
environment:
  ROS_DOMAIN_ID: "21"
nodes:
  - name: joint_state_bridge
    executable: joint_state_bridge
    parameters: {backend: rtde, robot_ip: 192.168.1.10, rtde_frequency: 500.0,
                 hardware_id: ur3-SERIAL}
  - name: stereo_camera
    executable: stereo_camera
    parameters: {backend: v4l2, stereo_device: /dev/video0, frame_rate: 10.0,
                 rig_file: /etc/robot_phm/stereo_rig.yaml,
                 target_file: /etc/robot_phm/charuco_target.yaml}
  - name: loop_executor
    executable: loop_executor
    parameters: {loop_file: /etc/robot_phm/my_loop.yaml, period_s: 86400.0, min_frames: 6}
  - name: health_estimator
    executable: health_estimator
    # The rig file calibrate-rig wrote (the camera's): the figures include its calibration's share.
    parameters: {data_dir: /var/lib/robot_phm, robot_id: ur3-SERIAL,
                 rig_file: /etc/robot_phm/stereo_rig.yaml,
                 target_file: /etc/robot_phm/charuco_target.yaml}
  - name: opcua_server
    executable: opcua_server
    parameters: {endpoint: "opc.tcp://0.0.0.0:4840/robot_phm/",
                 users_file: /etc/robot_phm/opcua_users.yaml,
                 certificate: /var/lib/robot_phm/opcua/server_cert.der,
                 private_key: /var/lib/robot_phm/opcua/server_key.pem,
                 pki_dir: /var/lib/robot_phm/opcua/pki}
  - name: metrics_exporter
    executable: metrics_exporter
    # Across the plant network: HTTPS with client certificates (the scrape job presents one).
    parameters: {address: 0.0.0.0, port: 9464, certfile: /etc/robot_phm/metrics.crt,
                 keyfile: /etc/robot_phm/metrics.key, client_cafile: /etc/robot_phm/plant-ca.crt}
