"""Plans and validated runs as files robot engineers open: ROS 2 messages in MCAP, or JSON.

The conventions, written once (planner/export/conventions.py says each topic and field):
- a plan is a ``trajectory_msgs/msg/JointTrajectory``: ``joint_names`` the hand's motors in
  motor order, positions in radians, ``time_from_start`` the waypoint's ``time_from_start_s``;
- a validated run is a recording of one run at the validator's 50 Hz contact sampling, from the
  plan's time 0 (the settled held grasp) to the end of what was simulated: commanded and
  simulated ``sensor_msgs/msg/JointState``, the object's ``geometry_msgs/msg/PoseStamped`` in
  the palm frame, each finger's contact normal force, and the verdict as a
  ``diagnostic_msgs/msg/DiagnosticArray``; the simulated scene (hand and object) rides along as
  a MuJoCo model attachment and a reference to the hand's MJCF.

Serialisation is the libraries': ``mcap`` and ``mcap-ros2-support`` (the ROS 2 definitions as
text schemas, ros2msg encoding, CDR). Nothing here imports grpc or mujoco.
"""

from planner.export.types import FileError, PlanFile, RunRecording, TrajectoryData, Verdict

__all__ = ["FileError", "PlanFile", "RunRecording", "TrajectoryData", "Verdict"]
