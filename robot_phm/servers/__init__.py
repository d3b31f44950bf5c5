"""Plant protocols without ROS, at the edge beside nodes/: the health figures per robot
(health_view), OPC UA, Prometheus and Foxglove's WebSocket."""
