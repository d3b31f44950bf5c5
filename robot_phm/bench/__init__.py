"""The benchmarks: one module per `robot-phm bench` target (kinematics, estimator, stereo, graph
and soak, detection, history). Each prints its figures and returns them; none asserts one (the
tests assert behaviour, a figure depends on the machine)."""
