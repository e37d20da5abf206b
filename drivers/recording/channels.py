"""Recording channel names and schema names (one MCAP topic per channel; Foxglove companions beside).

The live loop (daemon/loop.py) writes these topics through `Recorder.write(channel, t, message)`; the
message type decides the encoding, so any topic may carry any of the project's types:

| message type | topics written | schema |
|---|---|---|
| `Frame` | `<topic>`, `<topic>/meta` | foxglove.CompressedImage or .RawImage, vservo.FrameMeta |
|  | `<topic>/calibration`, `<topic>/depth` | foxglove.CameraCalibration, foxglove.RawImage 32FC1 |
|  | `<topic>/right` (a stereo frame's right view) | as `<topic>` |
| `Detections` | `<topic>`, `<topic>/annotations` | vservo.Detections, foxglove.ImageAnnotations |
| `Goal` | `<topic>`, `<topic>/annotations` | vservo.Goal, foxglove.ImageAnnotations |
| `RobotState` | `<topic>`, `/tf`, `/joint_states` | vservo.RobotState, foxglove.FrameTransforms, |
|  |  | sensor_msgs/JointState (the arm's link frames at q: robot_scene.py) |
| dict on TARGET_POSE | `<topic>`, `/tf` | vservo.Json, foxglove.FrameTransforms (optical -> tag) |
| `write_scene` | `/tf_static`, `/robot_description` | foxglove.FrameTransforms (tool0, tcp, camera, |
|  |  | goal), std_msgs/String (the URDF) |
|  | `/vservo/collision` | foxglove.SceneUpdate (obstacles, arm shapes: collision_scene.py) |
| `LawOutput` | `<topic>` | vservo.LawOutput |
| numpy twist (6,) | `<topic>` | vservo.Twist |
| dict (config, calibration, transitions, anything JSON) | `<topic>` | vservo.Json |
| dict on PLAN (a plan) | `<topic>`, `<topic>/annotations` | vservo.Json, foxglove.ImageAnnotations |

Per tick the loop writes FRAME first and everything belonging to that tick after it, so the reader can
group a run into ticks by file order.
"""

from __future__ import annotations

# topics the daemon's loop writes (daemon/loop.py)
FRAME = "/camera/image"
DETECTIONS = "/vservo/detections"
ROBOT_STATE = "/robot/state"
TWIST_RAW = "/vservo/twist_raw"  # speedL twist asked by the control law, before the safety filter
TWIST_CMD = "/vservo/twist_cmd"  # after the safety filter: what was sent
GOAL = "/vservo/goal"  # desired features
LAW = "/vservo/law"  # law output (V_C, error, diagnostics)
PLAN = "/vservo/plan"  # the `planned` law's plan, when made or re-made (servo/laws/planned.py plan_record)
TICK = "/vservo/tick"  # {"now": t} the time the pipeline was ticked with (replay needs it); with a board
# also "markers_used" and "markers_rejected": the ids of the markers servoed on and rejected as outliers
TARGET_POSE = "/vservo/target_pose"  # {"X_CT"}: the target pose in the camera frame the tick servoed on
STATE = "/vservo/state"  # state-machine transitions {"from", "to", "reason"}
STOP = "/vservo/stop"
SUMMARY = "/vservo/summary"
CONFIG = "/vservo/config"
CALIBRATION = "/vservo/calibration"
TF = "/tf"
TF_STATIC = "/tf_static"
JOINT_STATES = "/joint_states"
ROBOT_DESCRIPTION = "/robot_description"
COLLISION = "/vservo/collision"  # the collision model the safety filter keeps apart, as 3-D entities

# companion topic suffixes
META = "/meta"
CAMERA_INFO = "/calibration"
DEPTH = "/depth"
RIGHT = "/right"  # the right view of a stereo frame (its camera and X_RL are in the frame's meta)
ANNOTATIONS = "/annotations"

# schema names of the project's JSON messages
S_FRAME_META = "vservo.FrameMeta"
S_DETECTIONS = "vservo.Detections"
S_GOAL = "vservo.Goal"
S_ROBOT_STATE = "vservo.RobotState"
S_LAW = "vservo.LawOutput"
S_TWIST = "vservo.Twist"
S_JSON = "vservo.Json"
# the ROS schemas Foxglove's 3-D panel reads the arm from (JSON-encoded)
S_JOINT_STATE = "sensor_msgs/JointState"
S_STRING = "std_msgs/String"

# Foxglove frame id of the images and camera calibration: the optical frame (robot_scene.py)
FRAME_CAMERA = "camera_optical_frame"

# topics written once or on change, not every tick: the live view sends a new viewer their latest
# message (live_view.py); so is every camera's `<topic>/calibration`
LATCHED = frozenset({CONFIG, CALIBRATION, GOAL, GOAL + ANNOTATIONS, PLAN, PLAN + ANNOTATIONS, TF_STATIC,
                     ROBOT_DESCRIPTION, COLLISION, STATE, STOP, SUMMARY})


def latched(topic: str) -> bool:
    return topic in LATCHED or topic.endswith(CAMERA_INFO)


IMAGE_ENCODINGS = ("jpeg", "raw")
RECORDING_VERSION = "1"  # in the MCAP metadata record "vservo"; the reader refuses other versions
