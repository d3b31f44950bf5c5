"""From streams to assessments: joint buffer, static-window poses, the loop journal and the
health monitor that the estimator node and `robot-phm replay` share; the offline workflow
(calibrate, assess), the health diagnostics, a recording's replay, the history's tables. Pure:
no ROS here."""
