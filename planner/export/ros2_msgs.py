"""ROS 2 message definitions (Humble / Jazzy, common_interfaces), as the text schemas MCAP's
ros2msg encoding carries: the type's own definition, then each type it uses after a line of 80
'=' and ``MSG: package/Name`` (the layout rosbag2 writes, which Foxglove and mcap-ros2-support
read). Copied from the .msg files with their comments left out; field order and types are what
CDR depends on.
"""

from __future__ import annotations

_SEPARATOR = "=" * 80

# package/Name -> (definition, the types it uses directly)
DEFINITIONS: dict[str, tuple[str, tuple[str, ...]]] = {
    "builtin_interfaces/Time": ("int32 sec\nuint32 nanosec\n", ()),
    "builtin_interfaces/Duration": ("int32 sec\nuint32 nanosec\n", ()),
    "std_msgs/Header": ("builtin_interfaces/Time stamp\nstring frame_id\n", ("builtin_interfaces/Time",)),
    "trajectory_msgs/JointTrajectoryPoint": (
        "float64[] positions\nfloat64[] velocities\nfloat64[] accelerations\nfloat64[] effort\n"
        "builtin_interfaces/Duration time_from_start\n",
        ("builtin_interfaces/Duration",),
    ),
    "trajectory_msgs/JointTrajectory": (
        "std_msgs/Header header\nstring[] joint_names\nJointTrajectoryPoint[] points\n",
        ("std_msgs/Header", "trajectory_msgs/JointTrajectoryPoint"),
    ),
    "sensor_msgs/JointState": (
        "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n",
        ("std_msgs/Header",),
    ),
    "geometry_msgs/Point": ("float64 x\nfloat64 y\nfloat64 z\n", ()),
    "geometry_msgs/Vector3": ("float64 x\nfloat64 y\nfloat64 z\n", ()),
    "geometry_msgs/Quaternion": ("float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n", ()),
    "geometry_msgs/Pose": ("Point position\nQuaternion orientation\n", ("geometry_msgs/Point", "geometry_msgs/Quaternion")),
    "geometry_msgs/PoseStamped": ("std_msgs/Header header\nPose pose\n", ("std_msgs/Header", "geometry_msgs/Pose")),
    "geometry_msgs/Wrench": ("Vector3 force\nVector3 torque\n", ("geometry_msgs/Vector3",)),
    "geometry_msgs/WrenchStamped": ("std_msgs/Header header\nWrench wrench\n", ("std_msgs/Header", "geometry_msgs/Wrench")),
    "diagnostic_msgs/KeyValue": ("string key\nstring value\n", ()),
    "diagnostic_msgs/DiagnosticStatus": (
        "byte OK=0\nbyte WARN=1\nbyte ERROR=2\nbyte STALE=3\n"
        "byte level\nstring name\nstring message\nstring hardware_id\nKeyValue[] values\n",
        ("diagnostic_msgs/KeyValue",),
    ),
    "diagnostic_msgs/DiagnosticArray": (
        "std_msgs/Header header\nDiagnosticStatus[] status\n",
        ("std_msgs/Header", "diagnostic_msgs/DiagnosticStatus"),
    ),
    # Ours: each finger's contact with the object at one instant (no ROS type says "per finger").
    "regrasp_msgs/FingerContacts": (
        "std_msgs/Header header\n"
        "string[] fingers\n"
        "float64[] normal_force_n\n"  # each finger's strongest contact normal force, N (what the held rule reads)
        "geometry_msgs/Point[] point\n"  # force-weighted mean contact point, m, header.frame_id (NaN: no contact)
        "geometry_msgs/Vector3[] normal\n",  # unit direction of the finger's push on the object (0: no contact)
        ("std_msgs/Header", "geometry_msgs/Point", "geometry_msgs/Vector3"),
    ),
}


def _closure(name: str) -> list[str]:
    """Every type ``name`` uses, depth first, each once."""
    seen: list[str] = []

    def visit(n: str) -> None:
        for dep in DEFINITIONS[n][1]:
            if dep not in seen:
                seen.append(dep)
                visit(dep)

    visit(name)
    return seen


def schema_text(name: str) -> str:
    """The ros2msg schema text of ``name`` ("sensor_msgs/JointState"), dependencies included."""
    parts = [DEFINITIONS[name][0]]
    for dep in _closure(name):
        parts.append(f"{_SEPARATOR}\nMSG: {dep}\n{DEFINITIONS[dep][0]}")
    return "\n".join(parts)


def ros2_type(name: str) -> str:
    """The schema name MCAP files carry: "sensor_msgs/msg/JointState"."""
    package, message = name.split("/")
    return f"{package}/msg/{message}"
