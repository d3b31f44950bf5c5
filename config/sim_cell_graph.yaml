# The whole graph on the simulated UR3 cell: `robot-phm launch config/sim_cell_graph.yaml`.
# Then call the executor's ~/run service (or set period_s) to run the default loop.
format: robot_phm.launch
version: 1
environment:
  ROS_AUTOMATIC_DISCOVERY_RANGE: LOCALHOST
nodes:
  - name: joint_state_bridge
    executable: joint_state_bridge
    parameters: {backend: pybullet, time_scale: 2.0, rate: 125.0, truth_rate: 25.0}
  - name: stereo_camera
    executable: stereo_camera
    parameters: {backend: sim, frame_rate: 5.0, use_sim_time: true}
  - name: loop_executor
    executable: loop_executor
    parameters: {use_sim_time: true, period_s: 0.0, min_frames: 6}
  - name: health_estimator
    executable: health_estimator
    parameters: {use_sim_time: true, data_dir: out, robot_id: ur3-sim}
  # Plant dashboards (loopback): OPC UA for SCADA/HMI, Prometheus for Grafana, Foxglove live.
  # OPC UA users: `robot-phm opcua-user out/opcua/users.yaml NAME` (asks for the password).
  - name: opcua_server
    executable: opcua_server
    parameters: {endpoint: "opc.tcp://127.0.0.1:4840/robot_phm/", users_file: out/opcua/users.yaml,
                 certificate: out/opcua/server_cert.der, private_key: out/opcua/server_key.pem}
  - name: metrics_exporter
    executable: metrics_exporter
    parameters: {address: 127.0.0.1, port: 9464}
  - name: foxglove_bridge
    executable: foxglove_bridge
    parameters: {address: 127.0.0.1, port: 8765}
