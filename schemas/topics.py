"""The topic registry: the only place a topic string is spelled.

Every channel of a VPTwin log is one `Topic`: its name, the schema (message class) it carries, units and
nominal rate. Families of topics indexed by a seed `k` or a prediction name are built by the functions below,
and `classify(name)` maps any topic string back to its registry entry.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from google.protobuf.message import Message

from schemas import messages as m
from schemas.errors import BadNameError

FPS = 15.0  # frames and actions per second (the paper's control and camera rate)

JOINT_NAMES: tuple[str, ...] = (
    *(f"left_joint{i}" for i in range(1, 7)),
    "left_gripper",
    *(f"right_joint{i}" for i in range(1, 7)),
    "right_gripper",
)
JOINT_UNITS = "rad (joints), m (gripper opening)"
ACTION_DIM = len(JOINT_NAMES)
NUM_SEEDS = 10  # rollout seeds per episode (success: 0..9; failure context: 1..10)


@dataclass(frozen=True)
class Topic:
    name: str
    kind: str  # short registry name, e.g. "camera", "seed_camera" (index tables and docs use it)
    schema: type[Message]
    description: str
    units: str = ""
    rate_hz: float | None = None  # None: once per log, or irregular

    @property
    def schema_name(self) -> str:
        return self.schema.DESCRIPTOR.full_name


CAMERA = Topic(
    "/camera/third_view/image",
    "camera",
    m.RawImage,
    "real third-view camera frames, lossless rgb8",
    "rgb8",
    FPS,
)
ACTION = Topic(
    "/robot/action",
    "action",
    m.JointStates,
    "14-D joint position targets sent to the robot",
    JOINT_UNITS,
    FPS,
)
JOINT_STATE = Topic(
    "/robot/joint_state", "joint_state", m.JointStates, "14-D measured joint state", JOINT_UNITS, FPS
)
OBJECT_POSES = Topic(
    "/world/object_poses",
    "object_poses",
    m.FrameTransforms,
    "object poses in the table frame (simulated worlds only)",
    "m, unit quaternion",
    FPS,
)
EPISODE_META = Topic(
    "/episode/meta", "episode_meta", m.EpisodeMetaMsg, "episode metadata (also an MCAP metadata record)"
)
PLAN = Topic("/planner/plan", "plan", m.SymbolicPlan, "symbolic plan proposed for a substage")
ACTION_CHUNK = Topic(
    "/planner/action_chunk",
    "action_chunk",
    m.ActionChunk,
    "14-D action chunk proposed for a substage",
    JOINT_UNITS,
)
VERDICT = Topic(
    "/planner/verdict", "verdict", m.JudgeVerdict, "judge verdict on a proposal (b_sim, b_vp, feedback)"
)
TRIAL_OUTCOME = Topic(
    "/planner/trial_outcome", "trial_outcome", m.TrialOutcome, "planning trial: accepted vs executed outcome"
)
JUDGE_STILL = Topic(
    "/planner/judge_still", "judge_still", m.RawImage,
    "a still a judge saw, after its verdict (frame_id: which substage, source and fraction)", "rgb8",
)
VLM_CALL = Topic(
    "/planner/vlm", "vlm_call", m.VLMCall, "VLM request / reply exchanges (call, model, prompt, reply, latency, error)"
)
OUTCOME_LABEL = Topic(
    "/episode/label", "outcome_label", m.OutcomeLabel,
    "the outcome where no object poses measure it (a real rig): success or failure, labelled by the operator or a VLM",
)
BUS_GAP = Topic(
    "/bus/gap", "bus_gap", m.BusGap, "messages the bus recorder did not receive (sequence gap, publisher restart)"
)
# Runtime services: Zenoh queryables under these keys (requests and replies are batches of registry messages).
ROLLOUT_SERVICE = Topic(
    "/service/sim/rollout", "rollout_service", m.RolloutRequest, "sim pool: candidate rollouts -> seed clips"
)
PREDICT_SERVICE = Topic(
    "/service/predictor/predict", "predict_service", m.PredictRequest, "predictor: context + clips -> frames"
)
ROBOT_SERVICE = Topic(
    "/service/robot/command", "robot_service", m.RobotCommand, "robot: reset / execute a chunk / hold -> ack"
)
JUDGE_SERVICE = Topic(
    "/service/judge/verdict", "judge_service", m.JudgeRequest, "judge: a candidate's stills and seed-0 state -> verdict"
)
POLICY_SERVICE = Topic(
    "/service/policy/act", "policy_service", m.RobotAck,
    "open-loop policy: the observation after `steps` steps (camera frame, joint state) -> its action chunk",
)
ROBOT_ACK = Topic("/robot/ack", "robot_ack", m.RobotAck, "robot acknowledgement of a command (and its outcome)")
ROLLOUT_STATE = Topic(
    "/sim/rollout_state", "rollout_state", m.RolloutState, "seed-0 twin state along a rollout (what b_sim reads)"
)
# The live view of a running trial (`vptwin plan --bus`): each candidate's clips, frame by frame as the planner
# gets them (frame_id: "substage S round R frame I/N"); never in a trial log the orchestrator writes.
CANDIDATE_PREDICTION = Topic(
    "/planner/candidate/prediction/image", "candidate_prediction", m.RawImage,
    "a planning candidate's predicted frames, as the planner gets them", "rgb8",
)
# Control messages to the robot node: any sample on their keys acts (`vptwin bus estop`, the operator's go).
ESTOP = Topic(
    "/safety/estop", "estop", m.EmergencyStop, "emergency stop: every robot node holds, then disables its driver"
)
LAYOUT_READY = Topic(
    "/operator/layout_ready", "layout_ready", m.LayoutReady, "the operator has set out the layout a reset asked for"
)

STATIC_TOPICS: tuple[Topic, ...] = (
    CAMERA,
    ACTION,
    JOINT_STATE,
    OBJECT_POSES,
    EPISODE_META,
    PLAN,
    ACTION_CHUNK,
    VERDICT,
    TRIAL_OUTCOME,
    JUDGE_STILL,
    VLM_CALL,
    OUTCOME_LABEL,
    BUS_GAP,
    ROLLOUT_SERVICE,
    PREDICT_SERVICE,
    ROBOT_SERVICE,
    JUDGE_SERVICE,
    POLICY_SERVICE,
    ROBOT_ACK,
    ROLLOUT_STATE,
    CANDIDATE_PREDICTION,
    ESTOP,
    LAYOUT_READY,
)

_SEED_CAMERA = "/sim/seed/{k}/image"
_SEED_INFO = "/sim/seed/{k}/rollout"
_SEED_POSES = "/sim/seed/{k}/object_poses"
_CANDIDATE_SEED = "/planner/candidate/seed/{k}/image"
_PRED_CAMERA = "/prediction/{name}/image"
_PRED_INFO = "/prediction/{name}/info"
_NAME_BODY = r"[A-Za-z0-9][A-Za-z0-9_.\-]*"  # a prediction name: safe in a topic, a file name and SQL output
_NAME_RE = re.compile(f"^{_NAME_BODY}$")
_NODE_TOKEN = "/node/{name}/alive"


def seed_camera(k: int) -> Topic:
    return Topic(
        _SEED_CAMERA.format(k=int(k)),
        "seed_camera",
        m.RawImage,
        f"simulation rollout seed {k} frames",
        "rgb8",
        FPS,
    )


def seed_rollout(k: int) -> Topic:
    return Topic(
        _SEED_INFO.format(k=int(k)),
        "seed_rollout",
        m.SeedRollout,
        f"physics and placement perturbation of seed {k}",
    )


def seed_object_poses(k: int) -> Topic:
    return Topic(
        _SEED_POSES.format(k=int(k)),
        "seed_object_poses",
        m.FrameTransforms,
        f"object poses in rollout seed {k}",
        "m, unit quaternion",
        FPS,
    )


def candidate_seed_camera(k: int) -> Topic:
    return Topic(
        _CANDIDATE_SEED.format(k=int(k)),
        "candidate_seed",
        m.RawImage,
        f"a planning candidate's simulation rollout in seed {k}, as the planner gets it",
        "rgb8",
    )


def node_token(name: str) -> str:
    """The liveliness token a runtime node holds while it runs (gone: the node died or stopped)."""
    return _NODE_TOKEN.format(name=check_name(name))


def node_tokens() -> str:
    """The key pattern matching every node's liveliness token."""
    return _NODE_TOKEN.format(name="*")


def node_of_token(name: str) -> str | None:
    match = _NODE_TOKEN_RE.match(name)
    return match["name"] if match else None


def check_name(name: str) -> str:
    """`name` if it may name a prediction stream, else BadNameError (a user error: one line, exit 1)."""
    if not isinstance(name, str) or not _NAME_RE.match(name):
        raise BadNameError(f"prediction name {name!r} is not allowed: use letters, digits, '_', '-' and '.', "
                           f"starting with a letter or digit")
    return name


def prediction_camera(name: str) -> Topic:
    return Topic(
        _PRED_CAMERA.format(name=check_name(name)),
        "prediction_camera",
        m.RawImage,
        f"frames predicted by {name}",
        "rgb8",
        FPS,
    )


def prediction_info(name: str) -> Topic:
    return Topic(
        _PRED_INFO.format(name=check_name(name)),
        "prediction_info",
        m.PredictionInfo,
        f"model behind prediction {name}",
    )


def _pattern(template: str, group: str, body: str) -> re.Pattern:
    return re.compile(
        "^" + re.escape(template).replace(re.escape("{" + group + "}"), f"(?P<{group}>{body})") + "$"
    )


_FAMILIES = (
    (_pattern(_SEED_CAMERA, "k", r"\d+"), lambda g: seed_camera(int(g["k"]))),
    (_pattern(_SEED_INFO, "k", r"\d+"), lambda g: seed_rollout(int(g["k"]))),
    (_pattern(_SEED_POSES, "k", r"\d+"), lambda g: seed_object_poses(int(g["k"]))),
    # Only valid names: a foreign "/prediction/a b/image" is not ours (classify returns None, never raises).
    (_pattern(_PRED_CAMERA, "name", _NAME_BODY), lambda g: prediction_camera(g["name"])),
    (_pattern(_PRED_INFO, "name", _NAME_BODY), lambda g: prediction_info(g["name"])),
    (_pattern(_CANDIDATE_SEED, "k", r"\d+"), lambda g: candidate_seed_camera(int(g["k"]))),
)


_NODE_TOKEN_RE = _pattern(_NODE_TOKEN, "name", r"[^/]+")


def classify(name: str) -> Topic | None:
    """The registry entry for a topic string, or None when the topic is not ours."""
    for topic in STATIC_TOPICS:
        if topic.name == name:
            return topic
    for pattern, make in _FAMILIES:
        match = pattern.match(name)
        if match:
            return make(match.groupdict())
    return None


def seed_of(name: str) -> int | None:
    """The seed index k of a seed topic, else None."""
    for pattern, _ in _FAMILIES[:3]:
        match = pattern.match(name)
        if match:
            return int(match["k"])
    return None


def candidate_seed_of(name: str) -> int | None:
    """The seed index k of a candidate's seed clip topic, else None."""
    match = _FAMILIES[5][0].match(name)
    return int(match["k"]) if match else None


def prediction_name_of(name: str) -> str | None:
    match = _FAMILIES[3][0].match(name) or _FAMILIES[4][0].match(name)
    return match["name"] if match else None
