"""The ROS 2 interfaces atp speaks, as their definition files say them (fields and constants; comments
and blank lines dropped), keyed by full type name. They are facts of the ROS 2 Jazzy release:

- builtin_interfaces, action_msgs, service_msgs: ros2/rcl_interfaces (rolling, f6b3741, 2024-06-25,
  the 2.2.0 release, after Jazzy's)
- std_msgs, sensor_msgs, trajectory_msgs, geometry_msgs: ros2/common_interfaces (rolling, c0c0bc5,
  2024-11-27; the files used here have not changed there since 2022)
The hashes of JointState and JointTrajectory (which cover Header, Time, Duration and
JointTrajectoryPoint) equal those of Jazzy graphs (tests/test_ros2_wire.py).
- unique_identifier_msgs: ros2/unique_identifier_msgs 2.7.0
- control_msgs: ros-controls/control_msgs 5.8.0, the Jazzy line (5.x). The 6.x line (Rolling, later
  Kilted releases) adds `int32 index` and `int32 multi_dof_index` to FollowJointTrajectory's feedback;
  that changes the hash of the feedback message and of the action type only, not of the send_goal,
  get_result and cancel_goal services atp uses.

A message is `pkg/msg/Name`: its lines. A service `pkg/srv/Name`: request, `---`, response. An action
`pkg/action/Name`: goal, `---`, result, `---`, feedback. `atp_ros2.idl` derives the rest (requests,
responses, service events, an action's services and feedback message) as rosidl does.
"""

from __future__ import annotations

DEFINITIONS: dict[str, str] = {
    "builtin_interfaces/msg/Time": """
int32 sec
uint32 nanosec
""",
    "builtin_interfaces/msg/Duration": """
int32 sec
uint32 nanosec
""",
    "std_msgs/msg/Header": """
builtin_interfaces/Time stamp
string frame_id
""",
    "std_msgs/msg/String": """
string data
""",
    "sensor_msgs/msg/JointState": """
std_msgs/Header header
string[] name
float64[] position
float64[] velocity
float64[] effort
""",
    "trajectory_msgs/msg/JointTrajectory": """
std_msgs/Header header
string[] joint_names
JointTrajectoryPoint[] points
""",
    "trajectory_msgs/msg/JointTrajectoryPoint": """
float64[] positions
float64[] velocities
float64[] accelerations
float64[] effort
builtin_interfaces/Duration time_from_start
""",
    "trajectory_msgs/msg/MultiDOFJointTrajectory": """
std_msgs/Header header
string[] joint_names
MultiDOFJointTrajectoryPoint[] points
""",
    "trajectory_msgs/msg/MultiDOFJointTrajectoryPoint": """
geometry_msgs/Transform[] transforms
geometry_msgs/Twist[] velocities
geometry_msgs/Twist[] accelerations
builtin_interfaces/Duration time_from_start
""",
    "geometry_msgs/msg/Transform": """
Vector3 translation
Quaternion rotation
""",
    "geometry_msgs/msg/Twist": """
Vector3 linear
Vector3 angular
""",
    "geometry_msgs/msg/Vector3": """
float64 x
float64 y
float64 z
""",
    "geometry_msgs/msg/Quaternion": """
float64 x 0
float64 y 0
float64 z 0
float64 w 1
""",
    "unique_identifier_msgs/msg/UUID": """
uint8[16] uuid
""",
    "service_msgs/msg/ServiceEventInfo": """
uint8 REQUEST_SENT = 0
uint8 REQUEST_RECEIVED = 1
uint8 RESPONSE_SENT = 2
uint8 RESPONSE_RECEIVED = 3
uint8 event_type
builtin_interfaces/Time stamp
char[16] client_gid
int64 sequence_number
""",
    "action_msgs/msg/GoalInfo": """
unique_identifier_msgs/UUID goal_id
builtin_interfaces/Time stamp
""",
    "action_msgs/msg/GoalStatus": """
int8 STATUS_UNKNOWN   = 0
int8 STATUS_ACCEPTED  = 1
int8 STATUS_EXECUTING = 2
int8 STATUS_CANCELING = 3
int8 STATUS_SUCCEEDED = 4
int8 STATUS_CANCELED  = 5
int8 STATUS_ABORTED   = 6
GoalInfo goal_info
int8 status
""",
    "action_msgs/msg/GoalStatusArray": """
GoalStatus[] status_list
""",
    "action_msgs/srv/CancelGoal": """
GoalInfo goal_info
---
int8 ERROR_NONE=0
int8 ERROR_REJECTED=1
int8 ERROR_UNKNOWN_GOAL_ID=2
int8 ERROR_GOAL_TERMINATED=3
int8 return_code
GoalInfo[] goals_canceling
""",
    "control_msgs/msg/JointTolerance": """
string name
float64 position
float64 velocity
float64 acceleration
""",
    "control_msgs/msg/JointComponentTolerance": """
uint16 X_AXIS=1
uint16 Y_AXIS=2
uint16 Z_AXIS=3
uint16 TRANSLATION=4
uint16 ROTATION=5
string joint_name
uint16 component
float64 position
float64 velocity
float64 acceleration
""",
    "control_msgs/action/FollowJointTrajectory": """
trajectory_msgs/JointTrajectory trajectory
trajectory_msgs/MultiDOFJointTrajectory multi_dof_trajectory
JointTolerance[] path_tolerance
JointComponentTolerance[] component_path_tolerance
JointTolerance[] goal_tolerance
JointComponentTolerance[] component_goal_tolerance
builtin_interfaces/Duration goal_time_tolerance
---
int32 error_code
int32 SUCCESSFUL = 0
int32 INVALID_GOAL = -1
int32 INVALID_JOINTS = -2
int32 OLD_HEADER_TIMESTAMP = -3
int32 PATH_TOLERANCE_VIOLATED = -4
int32 GOAL_TOLERANCE_VIOLATED = -5
string error_string
---
std_msgs/Header header
string[] joint_names
trajectory_msgs/JointTrajectoryPoint desired
trajectory_msgs/JointTrajectoryPoint actual
trajectory_msgs/JointTrajectoryPoint error
string[] multi_dof_joint_names
trajectory_msgs/MultiDOFJointTrajectoryPoint multi_dof_desired
trajectory_msgs/MultiDOFJointTrajectoryPoint multi_dof_actual
trajectory_msgs/MultiDOFJointTrajectoryPoint multi_dof_error
""",
}

# The types atp uses by name.
JOINT_STATE = "sensor_msgs/msg/JointState"
JOINT_TRAJECTORY = "trajectory_msgs/msg/JointTrajectory"
FOLLOW_JOINT_TRAJECTORY = "control_msgs/action/FollowJointTrajectory"
CANCEL_GOAL = "action_msgs/srv/CancelGoal"
GOAL_STATUS_ARRAY = "action_msgs/msg/GoalStatusArray"
