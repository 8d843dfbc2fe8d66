"""The topics, frames and metadata of a plan file, in one place (README "Files").

Times: a message's log time and header stamp are nanoseconds from the plan's time 0 (the start
of execution: waypoint times, failure_time_s and the recording share that clock), so the
recording begins at 0 and a viewer's clock reads the validator's seconds.
"""

from __future__ import annotations

FORMAT = "regrasp-plan/1"  # JSON "format" and the MCAP metadata's; bumped when a field changes meaning

PALM_FRAME = "palm"  # the object pose and contacts are relative to the palm (the scene's world)

TOPIC_PLAN = "/regrasp/plan"  # trajectory_msgs/msg/JointTrajectory, one message at time 0
TOPIC_COMMANDED = "/regrasp/joint_states/commanded"  # sensor_msgs/msg/JointState: the motors, rad, the command in force
TOPIC_SIMULATED = "/regrasp/joint_states/simulated"  # sensor_msgs/msg/JointState: the MJCF's joints, rad and rad/s
TOPIC_OBJECT_POSE = "/regrasp/object_pose"  # geometry_msgs/msg/PoseStamped in PALM_FRAME
TOPIC_CONTACTS = "/regrasp/contacts"  # regrasp_msgs/msg/FingerContacts in PALM_FRAME
TOPIC_VERDICT = "/regrasp/verdict"  # diagnostic_msgs/msg/DiagnosticArray at the failure's time (the run's end when held)

TYPES = {
    TOPIC_PLAN: "trajectory_msgs/JointTrajectory",
    TOPIC_COMMANDED: "sensor_msgs/JointState",
    TOPIC_SIMULATED: "sensor_msgs/JointState",
    TOPIC_OBJECT_POSE: "geometry_msgs/PoseStamped",
    TOPIC_CONTACTS: "regrasp_msgs/FingerContacts",
    TOPIC_VERDICT: "diagnostic_msgs/DiagnosticArray",
}

METADATA_PLAN = "regrasp.plan"  # hand, format, held_rad (JSON list), info_* (free text)
METADATA_RECORDING = "regrasp.recording"  # run, sample_s, object_joint, scene_mjcf, scene attachment name
SCENE_ATTACHMENT = "scene.mjb"  # the simulated scene as MuJoCo saves a compiled model (mj_saveModel)
SCENE_MEDIA_TYPE = "application/vnd.mujoco.mjb"
VERDICT_NAME = "regrasp/validation"  # DiagnosticStatus.name

# A trajectory's waypoints must be this far apart in time, s (ValidateTrajectory's rule).
MIN_TIME_STEP_S = 0.01


def ns(time_s: float) -> int:
    """Nanoseconds of a time in seconds, as MCAP log times and ROS stamps count."""
    return int(round(time_s * 1e9))


def stamp(time_s: float) -> dict:
    """builtin_interfaces/Time (or Duration) of a non-negative time in seconds."""
    total = ns(time_s)
    return {"sec": total // 1_000_000_000, "nanosec": total % 1_000_000_000}


def seconds(stamp_msg) -> float:
    """Seconds of a decoded builtin_interfaces Time or Duration."""
    return float(stamp_msg.sec) + float(stamp_msg.nanosec) * 1e-9
