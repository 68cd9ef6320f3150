"""Protobuf message classes for every channel, standard Foxglove schemas first, our `vptwin.v1.*` for the rest.

The `vptwin.v1` messages are described here in Python (no protoc step); `file_descriptor_set(cls)` gives the
bytes MCAP stores as the schema, so Foxglove, Rerun and `mcap_protobuf` can decode our files without our code.
"""

from __future__ import annotations

from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.JointState_pb2 import JointState
from foxglove_schemas_protobuf.JointStates_pb2 import JointStates
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf import descriptor_pb2, descriptor_pool, timestamp_pb2
from google.protobuf.message import Message
from google.protobuf.message_factory import GetMessageClass

_F = descriptor_pb2.FieldDescriptorProto
_SCALARS = {
    "string": _F.TYPE_STRING,
    "bool": _F.TYPE_BOOL,
    "double": _F.TYPE_DOUBLE,
    "float": _F.TYPE_FLOAT,
    "int32": _F.TYPE_INT32,
    "int64": _F.TYPE_INT64,
    "uint32": _F.TYPE_UINT32,
}

# name -> [(field, type, repeated?)]. Field numbers follow list order: append only, never reorder (v1 is frozen
# once released; a breaking change gets `vptwin.v2`). "map" fields are map<string,string> (JSON inside values).
_V1_MESSAGES: dict[str, list[tuple[str, str, bool]]] = {
    "EpisodeMeta": [
        ("timestamp", "timestamp", False),
        ("episode_id", "string", False),
        ("family", "string", False),
        ("variant", "string", False),
        ("placement", "string", False),
        ("split", "string", False),
        ("setting", "string", False),
        ("outcome", "string", False),
        ("failure_mode", "string", False),
        ("fps", "double", False),
        ("width", "uint32", False),
        ("height", "uint32", False),
        ("seed", "int64", False),
        ("source_episode", "string", False),
        ("provenance", "map", False),
    ],
    # One per seed channel k: what that simulation rollout was sampled with.
    "SeedRollout": [
        ("timestamp", "timestamp", False),
        ("seed", "int32", False),
        ("setting", "string", False),
        ("physics", "map", False),  # parameter name -> value as text (JSON number or string)
        ("perturbation_axis", "string", False),  # "", "+x", "-x", "+y", "-y"
        ("perturbation_mm", "double", False),
        ("twin_usd", "string", False),  # content address (sha256) of the authored USD
    ],
    # Once per prediction stream: which model made the frames on the sibling image topic.
    "PredictionInfo": [
        ("timestamp", "timestamp", False),
        ("name", "string", False),
        ("model_id", "string", False),
        ("checkpoint_hash", "string", False),
        ("context_k", "int32", False),
        ("start_frame", "int32", False),
        ("source_episode", "string", False),
        ("source_sha256", "string", False),
        ("predictor_spec", "string", False),
        ("options", "map", False),
    ],
    "SymbolicPlan": [
        ("timestamp", "timestamp", False),
        ("trial_id", "string", False),
        ("substage", "int32", False),
        ("round", "int32", False),
        ("steps", "string", True),
        ("rationale", "string", False),
    ],
    # A 14-D action chunk, row-major (frames x 14); `joint_names` gives the column order.
    "ActionChunk": [
        ("timestamp", "timestamp", False),
        ("trial_id", "string", False),
        ("substage", "int32", False),
        ("round", "int32", False),
        ("joint_names", "string", True),
        ("values", "float", True),
        ("frames", "uint32", False),
        ("fps", "double", False),
    ],
    "JudgeVerdict": [
        ("timestamp", "timestamp", False),
        ("trial_id", "string", False),
        ("substage", "int32", False),
        ("round", "int32", False),
        ("b_sim", "bool", False),
        ("b_vp", "bool", False),
        ("accepted", "bool", False),
        ("feedback", "string", False),
        ("backend_id", "string", False),
        ("failure_code", "string", False),  # "" when both checks pass
        ("score", "double", False),  # closeness to success, what critic mode ranks candidates by
        ("shortfall", "double", True),  # world metres the failed action fell short by (empty: not measured)
        ("vp_judged", "bool", False),  # false: no predicted video was judged (b_vp is then meaningless)
    ],
    "TrialOutcome": [
        ("timestamp", "timestamp", False),
        ("trial_id", "string", False),
        ("planner", "string", False),
        ("accepted", "bool", False),
        ("executed_success", "bool", False),
        ("rounds", "int32", False),
        ("failure_mode", "string", False),
        # True: the policy makes no acceptance decision (open loop, executed without verification; the paper's
        # pi_0.5): `accepted` is meaningless and the critic reports "na". Absent in older logs: false (decided).
        ("no_decision", "bool", False),
    ],
    # One request / reply exchange with a VLM (one attempt of one call): what was asked, what came back. Images
    # are recorded by content (sha256, size), never their bytes; the API key is never recorded.
    "VLMCall": [
        ("timestamp", "timestamp", False),
        ("trial_id", "string", False),
        ("call", "string", False),  # scene_parse | locate | propose | judge | refine | motion_note | substages
        ("substage", "int32", False),
        ("round", "int32", False),
        ("attempt", "int32", False),  # 1 = first try; retries count up
        ("backend_id", "string", False),
        ("model", "string", False),
        ("url", "string", False),
        ("request", "string", False),  # the request body as JSON, each image replaced by its "sha256:..." ref
        ("images", "string", True),  # "sha256:<hex> <W>x<H> <format> <bytes> B", in request order
        ("reply", "string", False),  # the reply text (message content, or the raw body when it has none)
        ("latency_s", "double", False),
        ("http_status", "int32", False),  # 0: no HTTP answer (timeout, connection refused)
        ("error", "string", False),  # "" when the reply parsed and validated
        ("wall_time_ns", "int64", False),  # unix time the request was sent
    ],
    # Written by the bus recorder where a publisher's per-topic sequence numbers jump (messages lost on the way)
    # or restart under a new start epoch (the publisher was restarted). Missing range is inclusive; a restart
    # whose new incarnation lost nothing has missing = 0 (first = 0, last = -1): what the old one sent after
    # its last seen message cannot be known.
    "BusGap": [
        ("timestamp", "timestamp", False),
        ("topic", "string", False),
        ("publisher_id", "string", False),
        ("epoch_ns", "int64", False),  # start epoch of the incarnation the missing numbers belong to
        ("first_missing_seq", "int64", False),
        ("last_missing_seq", "int64", False),
        ("missing", "int64", False),
        ("restarted", "bool", False),
        ("previous_epoch_ns", "int64", False),  # 0 unless restarted
        ("last_seen_seq", "int64", False),  # the last sequence number seen before the gap (-1: none)
    ],
    # Runtime service requests (the head of a request batch, see vptwin_rt.runtime.wire). A rollout request
    # names the twin (trial, family, slot, variant, frame size, start joint state) and carries the committed
    # prefix and the candidate chunk, rows of 14 joint targets, row-major.
    "RolloutRequest": [
        ("timestamp", "timestamp", False),
        ("trial_id", "string", False),
        ("family", "string", False),
        ("placement", "string", False),
        ("variant", "string", False),
        ("seeds", "int32", True),
        ("width", "uint32", False),
        ("height", "uint32", False),
        ("q0", "double", True),
        ("prefix", "float", True),
        ("candidate", "float", True),
        ("skip_frames", "bool", False),  # only the seed-0 state is wanted (no rendering)
    ],
    # The judge node's service: one candidate's verdict. The head carries what the judge reads besides images
    # and the seed-0 state, as JSON (`context`: the motion note, the scene context, the drawer geometry and the
    # matched demo's episode id); the batch then holds the images and the RolloutState.
    "JudgeRequest": [
        ("timestamp", "timestamp", False),
        ("trial_id", "string", False),
        ("substage", "int32", False),  # -1: the whole-skill baseline
        ("round", "int32", False),
        ("task", "string", False),
        ("context", "string", False),
    ],
    # The first requested seed's state along a rollout, what the judge's b_sim reads: object poses
    # (frames x objects x 3 / x 4 wxyz), TCP positions per arm (frames x 3), drawer opening, final joint state.
    "RolloutState": [
        ("timestamp", "timestamp", False),
        ("seed", "int32", False),
        ("names", "string", True),
        ("positions", "double", True),
        ("quaternions", "double", True),
        ("left_tcp", "double", True),
        ("right_tcp", "double", True),
        ("opening", "double", True),  # empty: no drawer
        ("end_q", "double", True),
    ],
    # The robot node's service: reset to a layout, execute an action chunk (in the same batch), or hold.
    "RobotCommand": [
        ("timestamp", "timestamp", False),
        ("trial_id", "string", False),
        ("op", "string", False),  # reset | execute | hold
        ("family", "string", False),
        ("placement", "string", False),
        ("variant", "string", False),
        ("seed", "int64", False),
        ("width", "uint32", False),
        ("height", "uint32", False),
    ],
    # The robot's acknowledgement; after execute, the outcome of the executed episode so far.
    "RobotAck": [
        ("timestamp", "timestamp", False),
        ("trial_id", "string", False),
        ("op", "string", False),
        ("steps", "uint32", False),
        ("success", "bool", False),
        ("failure_mode", "string", False),
        ("reason", "string", False),
        ("time_ns", "int64", False),  # the robot's simulated clock after the command
    ],
    # Followed in its batch by the context frames (camera topic), the actions (one ActionChunk) and the seed
    # clips (seed image topics); answered by the frames and info of prediction stream `name`. With
    # anchor_frame, the first camera frame of the batch is the episode's first frame (the request's anchor).
    "PredictRequest": [
        ("timestamp", "timestamp", False),
        ("name", "string", False),
        ("fps", "double", False),
        ("anchor_frame", "bool", False),
    ],
}

PACKAGE = "vptwin.v1"


# Messages added after recordings' bytes were pinned live in a file of their own: every log stores the whole file
# of each schema it uses, so a message added to `_V1_MESSAGES` would change every recording (and its hash).
_RIG_MESSAGES: dict[str, list[tuple[str, str, bool]]] = {
    # Who or what decided an episode's (or a trial's) outcome where no object poses measure it (a real rig):
    # `by` is operator or vlm; `labeller` names them (the operator's name, the backend's id).
    "OutcomeLabel": [
        ("timestamp", "timestamp", False),
        ("trial_id", "string", False),  # "" for a recording
        ("success", "bool", False),
        ("failure_mode", "string", False),
        ("by", "string", False),
        ("labeller", "string", False),
        ("reason", "string", False),
        ("wall_time_ns", "int64", False),  # unix time the label was made
    ],
    # Control messages on the bus (`vptwin bus estop`, the operator's go): any sample on their keys acts, so a
    # payload that does not decode still stops the robot or confirms the layout.
    "EmergencyStop": [
        ("timestamp", "timestamp", False),
        ("reason", "string", False),
    ],
    "LayoutReady": [
        ("timestamp", "timestamp", False),
        ("operator", "string", False),
    ],
}
_FILES = {"vptwin/v1/records.proto": _V1_MESSAGES, "vptwin/v1/rig.proto": _RIG_MESSAGES}


def _build_file(file_name: str, messages: dict) -> descriptor_pb2.FileDescriptorProto:
    fdp = descriptor_pb2.FileDescriptorProto(
        name=file_name,
        package=PACKAGE,
        syntax="proto3",
        dependency=["google/protobuf/timestamp.proto"],
    )
    for message_name, fields in messages.items():
        msg = fdp.message_type.add(name=message_name)
        for number, (field, kind, repeated) in enumerate(fields, start=1):
            label = _F.LABEL_REPEATED if repeated else _F.LABEL_OPTIONAL
            if kind == "timestamp":
                msg.field.add(name=field, number=number, label=label, type=_F.TYPE_MESSAGE,
                              type_name=".google.protobuf.Timestamp")
            elif kind == "map":
                entry_name = "".join(p.capitalize() for p in field.split("_")) + "Entry"
                entry = msg.nested_type.add(name=entry_name)
                entry.options.map_entry = True
                entry.field.add(name="key", number=1, label=_F.LABEL_OPTIONAL, type=_F.TYPE_STRING)
                entry.field.add(name="value", number=2, label=_F.LABEL_OPTIONAL, type=_F.TYPE_STRING)
                msg.field.add(name=field, number=number, label=_F.LABEL_REPEATED, type=_F.TYPE_MESSAGE,
                              type_name=f".{PACKAGE}.{message_name}.{entry_name}")
            else:
                msg.field.add(name=field, number=number, label=label, type=_SCALARS[kind])
    return fdp


def _register_v1() -> dict[str, type[Message]]:
    pool = descriptor_pool.Default()
    for file_name, messages in _FILES.items():
        try:
            pool.FindFileByName(file_name)
        except KeyError:
            pool.Add(_build_file(file_name, messages))
    return {name: GetMessageClass(pool.FindMessageTypeByName(f"{PACKAGE}.{name}"))
            for messages in _FILES.values() for name in messages}


_V1 = _register_v1()
EpisodeMetaMsg = _V1["EpisodeMeta"]
SeedRollout = _V1["SeedRollout"]
PredictionInfo = _V1["PredictionInfo"]
SymbolicPlan = _V1["SymbolicPlan"]
ActionChunk = _V1["ActionChunk"]
JudgeVerdict = _V1["JudgeVerdict"]
TrialOutcome = _V1["TrialOutcome"]
BusGap = _V1["BusGap"]
RolloutRequest = _V1["RolloutRequest"]
PredictRequest = _V1["PredictRequest"]
RolloutState = _V1["RolloutState"]
JudgeRequest = _V1["JudgeRequest"]
RobotCommand = _V1["RobotCommand"]
RobotAck = _V1["RobotAck"]
VLMCall = _V1["VLMCall"]
OutcomeLabel = _V1["OutcomeLabel"]
EmergencyStop = _V1["EmergencyStop"]
LayoutReady = _V1["LayoutReady"]

# Every message class a channel may carry, by its full schema name.
BY_SCHEMA_NAME: dict[str, type[Message]] = {
    cls.DESCRIPTOR.full_name: cls
    for cls in (RawImage, JointStates, FrameTransforms, *_V1.values())
}


def file_descriptor_set(cls: type[Message]) -> bytes:
    """Serialized FileDescriptorSet of the message's file and everything it imports (dependencies first)."""
    fds = descriptor_pb2.FileDescriptorSet()
    seen: set[str] = set()

    def add(file_descriptor) -> None:
        if file_descriptor.name in seen:
            return
        seen.add(file_descriptor.name)
        for dep in file_descriptor.dependencies:
            add(dep)
        proto = descriptor_pb2.FileDescriptorProto()
        file_descriptor.CopyToProto(proto)
        fds.file.append(proto)

    add(cls.DESCRIPTOR.file)
    return fds.SerializeToString()


def timestamp(t_ns: int) -> timestamp_pb2.Timestamp:
    ts = timestamp_pb2.Timestamp()
    ts.FromNanoseconds(int(t_ns))
    return ts


def raw_image(rgb, t_ns: int = 0, frame_id: str = "third_view") -> RawImage:
    """An HxWx3 uint8 array as a rgb8 RawImage (`tobytes` copies row-major whatever the array's strides)."""
    h, w = rgb.shape[:2]
    return RawImage(timestamp=timestamp(t_ns), frame_id=frame_id, width=w, height=h, encoding="rgb8", step=w * 3,
                    data=rgb.astype("uint8", copy=False).tobytes())


__all__ = [
    "BY_SCHEMA_NAME",
    "ActionChunk",
    "BusGap",
    "EmergencyStop",
    "EpisodeMetaMsg",
    "FrameTransform",
    "FrameTransforms",
    "JointState",
    "JointStates",
    "JudgeVerdict",
    "LayoutReady",
    "OutcomeLabel",
    "PredictRequest",
    "PredictionInfo",
    "Quaternion",
    "RawImage",
    "RobotAck",
    "RobotCommand",
    "RolloutRequest",
    "RolloutState",
    "SeedRollout",
    "SymbolicPlan",
    "TrialOutcome",
    "VLMCall",
    "Vector3",
    "file_descriptor_set",
    "timestamp",
]
