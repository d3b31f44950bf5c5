"""From streams to assessments: joint buffer, static-window poses, the loop journal and the
health monitor that the estimator node and `robot-phm replay` share. Pure: no ROS here."""
