"""Topic and frame names of the node graph: one place, so nodes, tests and bags agree."""

JOINT_STATES = "/joint_states"                      # sensor_msgs/JointState
TARGET_POSE = "/stereo/target_pose"                 # geometry_msgs/PoseWithCovarianceStamped
LEFT_IMAGE = "/stereo/left/image_raw"               # sensor_msgs/Image (mono8)
RIGHT_IMAGE = "/stereo/right/image_raw"
DIAGNOSTICS = "/diagnostics"                        # diagnostic_msgs/DiagnosticArray
CLOCK = "/clock"                                    # rosgraph_msgs/Clock
# Simulation only: the target's true pose in the rig's left optical frame, from the simulated cell,
# which the simulated camera renders. Never subscribe to it outside a simulation.
SIM_TRUE_TARGET_POSE = "/sim/truth/camera_from_target"   # geometry_msgs/PoseStamped

LEFT_OPTICAL_FRAME = "stereo_left_optical"

JOINT_COMMAND = "/phm/joint_trajectory"             # trajectory_msgs/JointTrajectory (empty = stop)
ROBOT_STATE = "/phm/robot_state"                    # std_msgs/String, JSON (bridge -> executor)
# The controller's conditions at 1 Hz of sample time: {"stamp", "joint_temperatures_c" (n,),
# "speed_scaling", "payload_kg"} (bridge -> estimator; degC, the SI unit controllers report)
JOINT_CONDITIONS = "/phm/joint_conditions"          # std_msgs/String, JSON
STATIC_WINDOW = "/phm/static_window"                # std_msgs/String, JSON (executor -> estimator)
LOOP_STATUS = "/phm/loop_status"                    # std_msgs/String, JSON (executor -> estimator)
UR_DRIVER_JOINT_STATES = "/joint_states"            # what the official UR driver publishes
UR_DRIVER_COMMAND = "/scaled_joint_trajectory_controller/joint_trajectory"
ASSESSMENT = "/phm/assessment"                      # std_msgs/String, JSON summary of each one
JOINT_HEALTH = "/phm/joint_health"                  # std_msgs/Float64MultiArray, labelled
MODEL = "/phm/model"                                # std_msgs/String, model.json (latched)
COMPENSATE_REQUEST = "/phm/compensate/request"      # trajectory_msgs/JointTrajectory, nominal
COMPENSATE_RESULT = "/phm/compensate/result"        # trajectory_msgs/JointTrajectory, commands

# Shared by every cell of a graph: one /diagnostics for the plant (statuses carry the robot id as
# hardware_id). Every other topic belongs to a cell.
SHARED = frozenset({DIAGNOSTICS})


def local(name: str) -> str:
    """Return a cell's topic as a node names it: relative, so it resolves in the node's namespace
    (/joint_states in the root namespace, /cell_a/joint_states in /cell_a). The constants above
    are the root namespace's names, as bags record them."""
    return name if name in SHARED else name.lstrip("/")
