# Two simulated cells in one graph and one DDS domain, each in its namespace (/cell_a, a UR3;
# /cell_b, a 7-joint KUKA iiwa 14 read from its URDF) with its own robot id, both writing one
# PostgreSQL history; one OPC UA server and one Prometheus exporter in the root namespace serve
# both robots (kept apart by robot id). `robot-phm demo --fleet` runs it on a throw-away local
# PostgreSQL server, each cell its own loop. On a plant, set the history URL to your server; each
# estimator logs in as its own role (`robot-phm db grant --writer ROLE --robot-id ID`), its
# password in PGPASSFILE / ~/.pgpass, never here.
format: robot_phm.launch
version: 1
environment:
  ROS_AUTOMATIC_DISCOVERY_RANGE: LOCALHOST
nodes:
  - {name: joint_state_bridge, executable: joint_state_bridge, namespace: /cell_a,
     parameters: {backend: pybullet, time_scale: 2.0, rate: 125.0, truth_rate: 25.0,
                  hardware_id: ur3-cell-a}}
  - {name: stereo_camera, executable: stereo_camera, namespace: /cell_a,
     parameters: {backend: sim, frame_rate: 5.0, use_sim_time: true, hardware_id: rig-cell-a}}
  - {name: loop_executor, executable: loop_executor, namespace: /cell_a,
     parameters: {use_sim_time: true, period_s: 0.0, min_frames: 6, hardware_id: ur3-cell-a}}
  - {name: health_estimator, executable: health_estimator, namespace: /cell_a,
     parameters: {use_sim_time: true, data_dir: out/fleet/cell_a, robot_id: ur3-cell-a,
                  history: "postgresql://robot_phm_cell_a@127.0.0.1:5432/robot_phm"}}
  - {name: joint_state_bridge, executable: joint_state_bridge, namespace: /cell_b,
     parameters: {backend: pybullet, time_scale: 2.0, rate: 125.0, truth_rate: 25.0,
                  robot: config/robots/kuka_iiwa14.urdf, cell_file: config/kuka_iiwa14_cell.yaml,
                  hardware_id: kuka_iiwa14-cell-b, truth_file: config/sim_truth_iiwa14.yaml}}
  - {name: stereo_camera, executable: stereo_camera, namespace: /cell_b,
     parameters: {backend: sim, frame_rate: 5.0, use_sim_time: true, hardware_id: rig-cell-b}}
  - {name: loop_executor, executable: loop_executor, namespace: /cell_b,
     parameters: {use_sim_time: true, period_s: 0.0, min_frames: 6,
                  hardware_id: kuka_iiwa14-cell-b}}
  - {name: health_estimator, executable: health_estimator, namespace: /cell_b,
     parameters: {use_sim_time: true, data_dir: out/fleet/cell_b, robot_id: kuka_iiwa14-cell-b,
                  robot: config/robots/kuka_iiwa14.urdf,
                  history: "postgresql://robot_phm_cell_b@127.0.0.1:5432/robot_phm"}}
  - name: opcua_server
    executable: opcua_server
    parameters: {endpoint: "opc.tcp://127.0.0.1:4840/robot_phm/", users_file: out/opcua/users.yaml,
                 certificate: out/opcua/server_cert.der, private_key: out/opcua/server_key.pem}
  - name: metrics_exporter
    executable: metrics_exporter
    parameters: {address: 127.0.0.1, port: 9464}
