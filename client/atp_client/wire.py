"""Wire contract v1: the pydantic models of every request and reply (docs/wire.md, docs/schemas/).

Both sides share them: the service validates requests with them, the client builds requests and reads
replies with them, and `python -m atp_client.schema` writes the JSON Schema files other languages use.
Units: metres (goal, positions of via points, errors), radians (joints), seconds (times).
Shapes: positions (T, D) rad; velocities (T, D) rad/s; time_from_start (T,) s.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

WIRE_VERSION = 1
DEFAULT_PREFIX = "atp"
ERROR_CODES = ("invalid_argument", "unknown_model", "unreachable_goal", "infeasible_constraints", "internal")
ErrorCode = Literal["invalid_argument", "unknown_model", "unreachable_goal", "infeasible_constraints", "internal"]

# Limits of one request, refused with invalid_argument beyond them.
MAX_PAYLOAD_BYTES = 256 * 1024          # request payload
MAX_PLANS_PER_QUERY = 256               # plans one stream request may expand to
MAX_LIST_LENGTH = 4096                  # any list in a request

MAX_OBSTACLES = 256                     # per plan: request, named scene and service scene together
MAX_OBSTACLE_SIZE_M = 100.0
DEFAULT_CLEARANCE_M = 0.01
MAX_CLEARANCE_M = 0.5
MAX_ORIENTATION_TOLERANCE_RAD = 0.5     # goal_orientation / goal_axis tolerance_rad
SCENE_NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$"    # a key chunk: atp/scene/<name>

MSGPACK_ENCODING = "application/msgpack"
JSON_ENCODING = "application/json"

# Finite floats only: NaN and infinity are refused wherever a number is expected.
Finite = Annotated[float, Field(allow_inf_nan=False)]
Vec3 = Annotated[list[Finite], Field(min_length=3, max_length=3)]
FloatList = Annotated[list[Finite], Field(max_length=MAX_LIST_LENGTH)]


class _Strict(BaseModel):
    # strict: "1" is not an int and 1.5 is not an int; ints are accepted where floats are expected.
    model_config = ConfigDict(strict=True, extra="forbid")


# --- keys ----------------------------------------------------------------------------------------------
def key(prefix: str, name: str) -> str:
    """`<prefix>/<name>`: the shared queryables (plan, encode, models, health)."""
    return f"{prefix}/{name}"


def instance_key(prefix: str, instance_id: str, name: str) -> str:
    """`<prefix>/instance/<id>/<name>`: the same queryables of one instance, so a client can pick it."""
    return f"{prefix}/instance/{instance_id}/{name}"


def scene_key(prefix: str, name: str = "*") -> str:
    """`<prefix>/scene/<name>`: obstacles put by a perception node (JSON); the service subscribes."""
    return f"{prefix}/scene/{name}"


# A fresh session learns the others' queryables and tokens over its first moments: a query sent before
# then finds nothing. First queries wait up to this long (s) for a route before saying nothing answers.
DISCOVERY_WAIT_S = 1.0


def alive_key(prefix: str, instance_id: str = "*") -> str:
    """`<prefix>/alive/<id>`: the liveliness token of one service instance."""
    return f"{prefix}/alive/{instance_id}"


# --- requests ------------------------------------------------------------------------------------------
class ViaPointSpec(_Strict):
    """A via point at waypoint `index` (1..T-1) or `phase` in [0, 1]; exactly one of `joints` (D,) rad or
    `position` (3,) m. `tolerance` in rad (joints) or m (position); default from the service."""

    index: Annotated[int, Field(ge=1)] | None = None
    phase: Annotated[Finite, Field(ge=0.0, le=1.0)] | None = None
    joints: FloatList | None = None
    position: Vec3 | None = None
    tolerance: Annotated[Finite, Field(gt=0.0)] | None = None

    @model_validator(mode="after")
    def _exactly_one(self):
        if (self.index is None) == (self.phase is None):
            raise ValueError("a via point needs exactly one of index or phase")
        if (self.joints is None) == (self.position is None):
            raise ValueError("a via point needs exactly one of joints or position")
        return self


Size = Annotated[Finite, Field(gt=0.0, le=MAX_OBSTACLE_SIZE_M)]

_SHAPE_FIELDS = {"sphere": ("radius",), "box": ("half_extents",), "cylinder": ("radius", "height")}


class ObstacleSpec(_Strict):
    """One obstacle in the robot's base frame (m, rad): a sphere (`radius`), a box (`half_extents`, optional
    `rpy`) or a cylinder (`radius`, `height`, optional `rpy`; its axis is z before the rotation).
    `name` is reported in errors and by the simulator's contacts."""

    shape: Literal["sphere", "box", "cylinder"]
    center: Vec3
    radius: Size | None = None
    half_extents: Annotated[list[Size], Field(min_length=3, max_length=3)] | None = None
    height: Size | None = None
    rpy: Vec3 | None = None
    name: Annotated[str, Field(min_length=1, max_length=64)] | None = None

    @model_validator(mode="after")
    def _fields_of_shape(self):
        needs = _SHAPE_FIELDS[self.shape]
        for k in needs:
            if getattr(self, k) is None:
                raise ValueError(f"a {self.shape} needs {k}")
        for k in ("radius", "half_extents", "height"):
            if k not in needs and getattr(self, k) is not None:
                raise ValueError(f"a {self.shape} has no {k}")
        if self.shape == "sphere" and self.rpy is not None:
            raise ValueError("a sphere has no rpy")
        return self


ObstacleList = Annotated[list[ObstacleSpec], Field(max_length=MAX_OBSTACLES)]


class SceneMessage(_Strict):
    """What is put on `<prefix>/scene/<name>` (a bare JSON list of obstacles is accepted too), and the
    file of `atp-service up --scene`."""

    obstacles: ObstacleList = Field(default_factory=list)


Angle = Annotated[Finite, Field(gt=0.0, le=MAX_ORIENTATION_TOLERANCE_RAD)]


class GoalOrientationSpec(_Strict):
    """The hand's (the model's ee_link frame's) orientation at the end in the base frame: exactly one of
    `quaternion` [x, y, z, w] (ROS order; normalised, not zero) or `rpy` [roll, pitch, yaw] (rad, fixed
    axes as URDF). Met when the angle between the two is below `tolerance_rad` (default 0.001)."""

    quaternion: Annotated[list[Finite], Field(min_length=4, max_length=4)] | None = None
    rpy: Vec3 | None = None
    tolerance_rad: Angle | None = None

    @model_validator(mode="after")
    def _exactly_one(self):
        if (self.quaternion is None) == (self.rpy is None):
            raise ValueError("goal_orientation needs exactly one of quaternion or rpy")
        return self

    @field_validator("quaternion")
    @classmethod
    def _quaternion_not_zero(cls, v):
        if v is not None and sum(x * x for x in v) < 1e-18:
            raise ValueError("the quaternion is zero")
        return v


class GoalAxisSpec(_Strict):
    """At the end the hand-frame `axis` points along the base-frame `direction` (both normalised, not zero);
    rotation about it is free. Met when the angle between them is below `tolerance_rad` (default 0.01)."""

    axis: Vec3
    direction: Vec3
    tolerance_rad: Angle | None = None

    @field_validator("axis", "direction")
    @classmethod
    def _not_zero(cls, v):
        if sum(x * x for x in v) < 1e-18:
            raise ValueError("a zero vector has no direction")
        return v


class ConstraintsSpec(_Strict):
    """What the projection must meet besides the goal. start (D,) rad: the first waypoint;
    goal_tolerance_m: how close the hand must end to the goal (m); the hand's final orientation: at most
    one of hold_orientation (the decoder's own), goal_orientation (whole) and goal_axis (an axis along a
    direction, yaw free); obstacles: the arm keeps clearance_m (m, default 0.01) from each over the whole
    motion (added to the scenes' obstacles)."""

    start: FloatList | None = None
    start_velocity: FloatList | None = None     # (D,) rad/s at the start, a moving state; needs start
    # go on with the taught motion from this phase of it (a replan mid-motion); needs start. The planner's
    # bound (atp.plan.constraints.MAX_START_PHASE)
    start_phase: Annotated[Finite, Field(ge=0.0, le=0.98)] | None = None
    via_points: Annotated[list[ViaPointSpec], Field(max_length=64)] = Field(default_factory=list)
    joint_limits: bool = True
    hold_orientation: bool = False
    goal_tolerance_m: Annotated[Finite, Field(gt=0.0, le=0.1)] | None = None
    obstacles: ObstacleList = Field(default_factory=list)
    clearance_m: Annotated[Finite, Field(ge=0.0, le=MAX_CLEARANCE_M)] | None = None
    # at most one of hold_orientation, goal_orientation and goal_axis: the service refuses two, naming the field
    goal_orientation: GoalOrientationSpec | None = None
    goal_axis: GoalAxisSpec | None = None


class ZSweep(_Strict):
    """Vary one continuous channel: plan once per value (the other channels from `z`)."""

    channel: Annotated[int, Field(ge=0)]
    values: Annotated[list[Finite], Field(min_length=1, max_length=MAX_PLANS_PER_QUERY)]


class StreamSpec(_Strict):
    """Several plans from one query, one reply each. The plans are the product codes x z values x goals:
    `codes` "all" (every discrete code) or a list of indices, instead of `c`; `z_sweep` instead of one
    value of its channel; `goals` instead of `goal`."""

    codes: Literal["all"] | Annotated[list[Annotated[int, Field(ge=0)]], Field(min_length=1, max_length=64)] | None = None
    z_sweep: ZSweep | None = None
    goals: Annotated[list[Vec3], Field(min_length=1, max_length=MAX_PLANS_PER_QUERY)] | None = None


class PlanQuery(_Strict):
    """`<prefix>/plan`. goal (3,) m in the robot's base frame; c: discrete code index 0..K-1 or a one-hot
    list of K; z (Z,) continuous latent (default zeros); model name (default: the service's default model)
    and version (default: the newest loaded); project: run the projection (default true); duration_s:
    requested duration (stretched when the joints' velocity limits need longer)."""

    goal: Vec3 | None = None
    c: Annotated[int, Field(ge=0)] | Annotated[list[Finite], Field(min_length=1, max_length=64)] = 0
    z: FloatList | None = None
    model: Annotated[str, Field(min_length=1, max_length=64)] | None = None
    version: Annotated[int, Field(ge=1)] | None = None
    constraints: ConstraintsSpec = Field(default_factory=ConstraintsSpec)
    project: bool = True
    duration_s: Finite | None = None
    format: Literal["json", "msgpack"] | None = None
    stream: StreamSpec | None = None
    scene: Annotated[str, Field(pattern=SCENE_NAME_PATTERN)] | None = None

    @model_validator(mode="after")
    def _goal_given(self):
        if self.goal is None and (self.stream is None or self.stream.goals is None):
            raise ValueError("goal is required (or stream.goals)")
        return self

    def code_index(self) -> int:
        """c as an index; a one-hot list must have exactly one 1 and zeros elsewhere."""
        if isinstance(self.c, int):
            return self.c
        ones = [i for i, v in enumerate(self.c) if v == 1.0]
        if len(ones) != 1 or any(v != 0.0 for i, v in enumerate(self.c) if i != ones[0]):
            raise ValueError("c as a list must be one-hot (one 1, zeros elsewhere)")
        return ones[0]


class EncodeQuery(_Strict):
    """`<prefix>/encode`: a trajectory positions (T, D) rad in, its latent code out."""

    positions: Annotated[list[Annotated[list[Finite], Field(max_length=64)]], Field(min_length=1, max_length=1024)]
    model: Annotated[str, Field(min_length=1, max_length=64)] | None = None
    version: Annotated[int, Field(ge=1)] | None = None
    format: Literal["json", "msgpack"] | None = None


# --- replies -------------------------------------------------------------------------------------------
class ModelRef(BaseModel):
    name: str
    version: int


class SceneRef(BaseModel):
    """A scene a plan was checked against: `name`, `version` (1 for the first put the service received,
    counting up; the service scene is version 1), `source` ("published" on <prefix>/scene/<name>, or
    "service": atp-service up --scene) and its number of obstacles."""

    name: str
    version: int
    source: Literal["published", "service"]
    obstacles: int


class PlanReply(BaseModel):
    """One plan. positions (T, D) rad; velocities (T, D) rad/s; time_from_start (T,) s; errors in m.
    `index`/`count`: this plan's place in its stream (0 and 1 for a single plan)."""

    wire_version: int = WIRE_VERSION
    index: int = 0
    count: int = 1
    joint_names: list[str]
    positions: list[list[float]]
    velocities: list[list[float]]
    time_from_start: list[float]
    duration_s: float
    stretched: bool
    goal: list[float]
    goal_error_m: float
    raw_goal_error_m: float
    via_errors: list[float]
    converged: bool
    iterations: int
    c: int
    z: list[float]
    model: ModelRef
    instance: str
    timing_ms: dict[str, float]
    min_clearance_m: float | None = None   # with obstacles: the arm model's certified smallest distance (m)
    # with obstacles: what the collision-free motion started from: "decoded" (the decoded motion, bent
    # around them), "other_final_posture" (the decoded motion bent onto another final posture first),
    # "restart" (smooth noise around the decoded motion), "sampled" (a sampling-based path: not the
    # taught style); null without obstacles
    avoidance: str | None = None
    scenes: list[SceneRef] = Field(default_factory=list)
    # with goal_orientation, goal_axis or hold_orientation: the angle between the hand's final orientation and
    # the target (rad), and the decoder's; null without one
    goal_orientation_error_rad: float | None = None
    raw_goal_orientation_error_rad: float | None = None
    # the orientation target the plan met: {"quaternion": [x, y, z, w], "tolerance_rad"} (goal_orientation, and
    # hold_orientation's decoded one) or {"axis", "direction", "tolerance_rad"} (goal_axis); the simulator's
    # execution report measures the hand against it (final_orientation_error_rad)
    goal_orientation: dict | None = None


class EncodeReply(BaseModel):
    """c: most likely code; c_probs (K,); z (Z,) posterior mean; predicted_goal (3,) m."""

    wire_version: int = WIRE_VERSION
    c: int
    c_probs: list[float]
    z: list[float]
    predicted_goal: list[float]
    model: ModelRef
    instance: str


class ModelInfo(BaseModel):
    name: str
    version: int
    versions: list[int]           # every loaded version of this name
    default: bool                 # the model used when a request names none
    latent_discrete: int          # K
    latent_continuous: int        # Z
    num_waypoints: int            # T
    joint_names: list[str]
    robot: str                    # the model's robot (its URDF's name)
    ee_link: str                  # the chain's tip link: goals are its frame's origin
    home: list[float]             # (D,) rad: where plans start unless a request gives a start
    goal_region: dict             # box_m (3 x [lower, upper]) m, margin_m, source, points_m (training goals):
                                  # goals within margin_m of a training goal are planned, others refused
    manifest: dict


class RefusedModel(BaseModel):
    path: str
    reason: str


class ModelsReply(BaseModel):
    wire_version: int = WIRE_VERSION
    instance: str
    models: list[ModelInfo]
    refused: list[RefusedModel]


class HealthReply(BaseModel):
    wire_version: int = WIRE_VERSION
    status: Literal["ok", "no_models", "stopping"]
    instance: str
    uptime_s: float
    models: list[str]             # "name/vN"
    queued_plans: int
    plans_served: int
    errors_replied: int


class ModelDetailQuery(_Strict):
    """`<prefix>/model`: what a remote client needs to draw one model version (default: the default
    model, its newest loaded version). Selector parameters `model`, `version`, `format`."""

    model: Annotated[str, Field(min_length=1, max_length=64)] | None = None
    version: Annotated[int, Field(ge=1)] | None = None
    format: Literal["json", "msgpack"] | None = None


class ScenesQuery(_Strict):
    """`<prefix>/scenes`: the scenes an instance holds, with their obstacles (what a page draws a plan's
    scenes with). Selector parameters `name` (only the scenes of that name), `format`."""

    name: Annotated[str, Field(pattern=SCENE_NAME_PATTERN)] | None = None
    format: Literal["json", "msgpack"] | None = None


class SceneInfo(BaseModel):
    """One scene as the instance holds it: `name`, `version` and `source` as in a plan's SceneRef;
    `model`: the model a service scene applies to (None: every model; always None when published);
    `obstacles`: the wire obstacles of that version; `error`: why the newest put was refused (then
    `obstacles` is empty and plans naming the scene are refused until a valid put arrives)."""

    name: str
    version: int
    source: Literal["published", "service"]
    model: str | None = None
    obstacles: list[dict]
    error: str | None = None


class ScenesReply(BaseModel):
    instance: str
    scenes: list[SceneInfo]


class ModelFileQuery(_Strict):
    """`<prefix>/model/file`: the bytes of one of a version's robot files, by its `path` as listed in
    `robot.files` of the model reply (relative, POSIX separators)."""

    model: Annotated[str, Field(min_length=1, max_length=64)] | None = None
    version: Annotated[int, Field(ge=1)] | None = None
    path: Annotated[str, Field(min_length=1, max_length=512)]


class RobotFile(BaseModel):
    path: str                     # relative to the robot folder, POSIX separators
    bytes: int
    sha256: str


class RobotFiles(BaseModel):
    """The model's robot as files: `urdf` is one of `files`; `mesh_files` maps each mesh filename
    written in the URDF to the listed file it resolves to (meshes that resolve outside the robot folder
    or do not exist are in `missing`)."""

    name: str
    ee_link: str
    base_link: str | None = None
    joint_names: list[str]
    urdf: str
    files: list[RobotFile]
    mesh_files: dict[str, str]
    missing: list[str]


class Demonstration(BaseModel):
    """One demonstration: positions (T, D) rad; ee_positions_m (T, 3) its hand path (the model's FK);
    c, z its code in the model's latent table (null when the manifest has none)."""

    label: str
    c: int | None
    z: list[float] | None
    positions: list[list[float]]
    ee_positions_m: list[list[float]]


class ModelDetailReply(BaseModel):
    """`<prefix>/model` reply. `demonstrations` is null when the files the manifest names cannot be
    found (or their sha256 does not match); `demonstrations_note` says why."""

    wire_version: int = WIRE_VERSION
    instance: str
    model: ModelRef
    manifest: dict
    home: list[float]             # (D,) rad: where this version's plans start
    goal_region: dict             # as in the models reply: box_m, margin_m, source, points_m
    robot: RobotFiles
    demonstrations: list[Demonstration] | None
    demonstrations_note: str | None = None


class ErrorReply(BaseModel):
    """The payload of every `reply_err`, JSON always. `index`: the failed plan's place in a stream;
    `retryable`: another instance may answer (this one is shutting down)."""

    code: ErrorCode
    message: str
    field: str | None = None
    index: int | None = None
    retryable: bool = False


SCHEMA_MODELS = {
    "plan_query": PlanQuery, "plan_reply": PlanReply, "encode_query": EncodeQuery, "encode_reply": EncodeReply,
    "models_reply": ModelsReply, "health_reply": HealthReply, "error_reply": ErrorReply,
    "model_detail_query": ModelDetailQuery, "model_file_query": ModelFileQuery, "model_detail_reply": ModelDetailReply,
    "scene_message": SceneMessage, "scenes_query": ScenesQuery, "scenes_reply": ScenesReply,
}

