import datetime

from google.protobuf import timestamp_pb2 as _timestamp_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class Mode(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    MODE_UNSPECIFIED: _ClassVar[Mode]
    MODE_3DOF: _ClassVar[Mode]
    MODE_6DOF: _ClassVar[Mode]

class State(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    STATE_UNSPECIFIED: _ClassVar[State]
    STATE_ACCEPTED: _ClassVar[State]
    STATE_PLANNING: _ClassVar[State]
    STATE_PLANNED: _ClassVar[State]
    STATE_OBSERVING: _ClassVar[State]
    STATE_DONE: _ClassVar[State]
    STATE_INCOMPLETE: _ClassVar[State]
    STATE_ERROR: _ClassVar[State]
    STATE_CANCELLED: _ClassVar[State]
MODE_UNSPECIFIED: Mode
MODE_3DOF: Mode
MODE_6DOF: Mode
STATE_UNSPECIFIED: State
STATE_ACCEPTED: State
STATE_PLANNING: State
STATE_PLANNED: State
STATE_OBSERVING: State
STATE_DONE: State
STATE_INCOMPLETE: State
STATE_ERROR: State
STATE_CANCELLED: State

class Vector3(_message.Message):
    __slots__ = ("x", "y", "z")
    X_FIELD_NUMBER: _ClassVar[int]
    Y_FIELD_NUMBER: _ClassVar[int]
    Z_FIELD_NUMBER: _ClassVar[int]
    x: float
    y: float
    z: float
    def __init__(self, x: _Optional[float] = ..., y: _Optional[float] = ..., z: _Optional[float] = ...) -> None: ...

class Quaternion(_message.Message):
    __slots__ = ("x", "y", "z", "w")
    X_FIELD_NUMBER: _ClassVar[int]
    Y_FIELD_NUMBER: _ClassVar[int]
    Z_FIELD_NUMBER: _ClassVar[int]
    W_FIELD_NUMBER: _ClassVar[int]
    x: float
    y: float
    z: float
    w: float
    def __init__(self, x: _Optional[float] = ..., y: _Optional[float] = ..., z: _Optional[float] = ..., w: _Optional[float] = ...) -> None: ...

class Pose(_message.Message):
    __slots__ = ("position", "orientation")
    POSITION_FIELD_NUMBER: _ClassVar[int]
    ORIENTATION_FIELD_NUMBER: _ClassVar[int]
    position: Vector3
    orientation: Quaternion
    def __init__(self, position: _Optional[_Union[Vector3, _Mapping]] = ..., orientation: _Optional[_Union[Quaternion, _Mapping]] = ...) -> None: ...

class CompressedImage(_message.Message):
    __slots__ = ("timestamp", "frame_id", "data", "format")
    TIMESTAMP_FIELD_NUMBER: _ClassVar[int]
    FRAME_ID_FIELD_NUMBER: _ClassVar[int]
    DATA_FIELD_NUMBER: _ClassVar[int]
    FORMAT_FIELD_NUMBER: _ClassVar[int]
    timestamp: _timestamp_pb2.Timestamp
    frame_id: str
    data: bytes
    format: str
    def __init__(self, timestamp: _Optional[_Union[datetime.datetime, _timestamp_pb2.Timestamp, _Mapping]] = ..., frame_id: _Optional[str] = ..., data: _Optional[bytes] = ..., format: _Optional[str] = ...) -> None: ...

class RawImage(_message.Message):
    __slots__ = ("timestamp", "frame_id", "width", "height", "encoding", "step", "data")
    TIMESTAMP_FIELD_NUMBER: _ClassVar[int]
    FRAME_ID_FIELD_NUMBER: _ClassVar[int]
    WIDTH_FIELD_NUMBER: _ClassVar[int]
    HEIGHT_FIELD_NUMBER: _ClassVar[int]
    ENCODING_FIELD_NUMBER: _ClassVar[int]
    STEP_FIELD_NUMBER: _ClassVar[int]
    DATA_FIELD_NUMBER: _ClassVar[int]
    timestamp: _timestamp_pb2.Timestamp
    frame_id: str
    width: int
    height: int
    encoding: str
    step: int
    data: bytes
    def __init__(self, timestamp: _Optional[_Union[datetime.datetime, _timestamp_pb2.Timestamp, _Mapping]] = ..., frame_id: _Optional[str] = ..., width: _Optional[int] = ..., height: _Optional[int] = ..., encoding: _Optional[str] = ..., step: _Optional[int] = ..., data: _Optional[bytes] = ...) -> None: ...

class CameraCalibration(_message.Message):
    __slots__ = ("timestamp", "frame_id", "width", "height", "distortion_model", "D", "K", "R", "P")
    TIMESTAMP_FIELD_NUMBER: _ClassVar[int]
    FRAME_ID_FIELD_NUMBER: _ClassVar[int]
    WIDTH_FIELD_NUMBER: _ClassVar[int]
    HEIGHT_FIELD_NUMBER: _ClassVar[int]
    DISTORTION_MODEL_FIELD_NUMBER: _ClassVar[int]
    D_FIELD_NUMBER: _ClassVar[int]
    K_FIELD_NUMBER: _ClassVar[int]
    R_FIELD_NUMBER: _ClassVar[int]
    P_FIELD_NUMBER: _ClassVar[int]
    timestamp: _timestamp_pb2.Timestamp
    frame_id: str
    width: int
    height: int
    distortion_model: str
    D: _containers.RepeatedScalarFieldContainer[float]
    K: _containers.RepeatedScalarFieldContainer[float]
    R: _containers.RepeatedScalarFieldContainer[float]
    P: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, timestamp: _Optional[_Union[datetime.datetime, _timestamp_pb2.Timestamp, _Mapping]] = ..., frame_id: _Optional[str] = ..., width: _Optional[int] = ..., height: _Optional[int] = ..., distortion_model: _Optional[str] = ..., D: _Optional[_Iterable[float]] = ..., K: _Optional[_Iterable[float]] = ..., R: _Optional[_Iterable[float]] = ..., P: _Optional[_Iterable[float]] = ...) -> None: ...

class FrameTransform(_message.Message):
    __slots__ = ("timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation")
    TIMESTAMP_FIELD_NUMBER: _ClassVar[int]
    PARENT_FRAME_ID_FIELD_NUMBER: _ClassVar[int]
    CHILD_FRAME_ID_FIELD_NUMBER: _ClassVar[int]
    TRANSLATION_FIELD_NUMBER: _ClassVar[int]
    ROTATION_FIELD_NUMBER: _ClassVar[int]
    timestamp: _timestamp_pb2.Timestamp
    parent_frame_id: str
    child_frame_id: str
    translation: Vector3
    rotation: Quaternion
    def __init__(self, timestamp: _Optional[_Union[datetime.datetime, _timestamp_pb2.Timestamp, _Mapping]] = ..., parent_frame_id: _Optional[str] = ..., child_frame_id: _Optional[str] = ..., translation: _Optional[_Union[Vector3, _Mapping]] = ..., rotation: _Optional[_Union[Quaternion, _Mapping]] = ...) -> None: ...

class DepthImage(_message.Message):
    __slots__ = ("compressed", "raw", "scale")
    COMPRESSED_FIELD_NUMBER: _ClassVar[int]
    RAW_FIELD_NUMBER: _ClassVar[int]
    SCALE_FIELD_NUMBER: _ClassVar[int]
    compressed: CompressedImage
    raw: RawImage
    scale: float
    def __init__(self, compressed: _Optional[_Union[CompressedImage, _Mapping]] = ..., raw: _Optional[_Union[RawImage, _Mapping]] = ..., scale: _Optional[float] = ...) -> None: ...

class RGBDFrame(_message.Message):
    __slots__ = ("timestamp", "frame_id", "robot_id", "sequence", "color", "depth", "calibration", "camera_to_base", "executed")
    TIMESTAMP_FIELD_NUMBER: _ClassVar[int]
    FRAME_ID_FIELD_NUMBER: _ClassVar[int]
    ROBOT_ID_FIELD_NUMBER: _ClassVar[int]
    SEQUENCE_FIELD_NUMBER: _ClassVar[int]
    COLOR_FIELD_NUMBER: _ClassVar[int]
    DEPTH_FIELD_NUMBER: _ClassVar[int]
    CALIBRATION_FIELD_NUMBER: _ClassVar[int]
    CAMERA_TO_BASE_FIELD_NUMBER: _ClassVar[int]
    EXECUTED_FIELD_NUMBER: _ClassVar[int]
    timestamp: _timestamp_pb2.Timestamp
    frame_id: str
    robot_id: str
    sequence: int
    color: CompressedImage
    depth: DepthImage
    calibration: CameraCalibration
    camera_to_base: FrameTransform
    executed: Executed
    def __init__(self, timestamp: _Optional[_Union[datetime.datetime, _timestamp_pb2.Timestamp, _Mapping]] = ..., frame_id: _Optional[str] = ..., robot_id: _Optional[str] = ..., sequence: _Optional[int] = ..., color: _Optional[_Union[CompressedImage, _Mapping]] = ..., depth: _Optional[_Union[DepthImage, _Mapping]] = ..., calibration: _Optional[_Union[CameraCalibration, _Mapping]] = ..., camera_to_base: _Optional[_Union[FrameTransform, _Mapping]] = ..., executed: _Optional[_Union[Executed, _Mapping]] = ...) -> None: ...

class ObjectRef(_message.Message):
    __slots__ = ("word", "instance")
    WORD_FIELD_NUMBER: _ClassVar[int]
    INSTANCE_FIELD_NUMBER: _ClassVar[int]
    word: str
    instance: int
    def __init__(self, word: _Optional[str] = ..., instance: _Optional[int] = ...) -> None: ...

class Executed(_message.Message):
    __slots__ = ("iteration", "moved")
    ITERATION_FIELD_NUMBER: _ClassVar[int]
    MOVED_FIELD_NUMBER: _ClassVar[int]
    iteration: int
    moved: _containers.RepeatedCompositeFieldContainer[ObjectRef]
    def __init__(self, iteration: _Optional[int] = ..., moved: _Optional[_Iterable[_Union[ObjectRef, _Mapping]]] = ...) -> None: ...

class Task(_message.Message):
    __slots__ = ("task_id", "prompt", "objects", "mode", "seed")
    TASK_ID_FIELD_NUMBER: _ClassVar[int]
    PROMPT_FIELD_NUMBER: _ClassVar[int]
    OBJECTS_FIELD_NUMBER: _ClassVar[int]
    MODE_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    task_id: str
    prompt: str
    objects: _containers.RepeatedScalarFieldContainer[str]
    mode: Mode
    seed: int
    def __init__(self, task_id: _Optional[str] = ..., prompt: _Optional[str] = ..., objects: _Optional[_Iterable[str]] = ..., mode: _Optional[_Union[Mode, str]] = ..., seed: _Optional[int] = ...) -> None: ...

class ObjectPlan(_message.Message):
    __slots__ = ("word", "instance", "goal_instance", "pick", "place", "transform", "dx", "dy", "dz", "theta", "fitness", "rmse", "within_tolerance", "units", "readings", "step", "staged", "carries", "disturbed", "overlaps")
    WORD_FIELD_NUMBER: _ClassVar[int]
    INSTANCE_FIELD_NUMBER: _ClassVar[int]
    GOAL_INSTANCE_FIELD_NUMBER: _ClassVar[int]
    PICK_FIELD_NUMBER: _ClassVar[int]
    PLACE_FIELD_NUMBER: _ClassVar[int]
    TRANSFORM_FIELD_NUMBER: _ClassVar[int]
    DX_FIELD_NUMBER: _ClassVar[int]
    DY_FIELD_NUMBER: _ClassVar[int]
    DZ_FIELD_NUMBER: _ClassVar[int]
    THETA_FIELD_NUMBER: _ClassVar[int]
    FITNESS_FIELD_NUMBER: _ClassVar[int]
    RMSE_FIELD_NUMBER: _ClassVar[int]
    WITHIN_TOLERANCE_FIELD_NUMBER: _ClassVar[int]
    UNITS_FIELD_NUMBER: _ClassVar[int]
    READINGS_FIELD_NUMBER: _ClassVar[int]
    STEP_FIELD_NUMBER: _ClassVar[int]
    STAGED_FIELD_NUMBER: _ClassVar[int]
    CARRIES_FIELD_NUMBER: _ClassVar[int]
    DISTURBED_FIELD_NUMBER: _ClassVar[int]
    OVERLAPS_FIELD_NUMBER: _ClassVar[int]
    word: str
    instance: int
    goal_instance: int
    pick: Pose
    place: Pose
    transform: _containers.RepeatedScalarFieldContainer[float]
    dx: float
    dy: float
    dz: float
    theta: float
    fitness: float
    rmse: float
    within_tolerance: bool
    units: str
    readings: int
    step: int
    staged: bool
    carries: _containers.RepeatedCompositeFieldContainer[ObjectRef]
    disturbed: str
    overlaps: str
    def __init__(self, word: _Optional[str] = ..., instance: _Optional[int] = ..., goal_instance: _Optional[int] = ..., pick: _Optional[_Union[Pose, _Mapping]] = ..., place: _Optional[_Union[Pose, _Mapping]] = ..., transform: _Optional[_Iterable[float]] = ..., dx: _Optional[float] = ..., dy: _Optional[float] = ..., dz: _Optional[float] = ..., theta: _Optional[float] = ..., fitness: _Optional[float] = ..., rmse: _Optional[float] = ..., within_tolerance: _Optional[bool] = ..., units: _Optional[str] = ..., readings: _Optional[int] = ..., step: _Optional[int] = ..., staged: _Optional[bool] = ..., carries: _Optional[_Iterable[_Union[ObjectRef, _Mapping]]] = ..., disturbed: _Optional[str] = ..., overlaps: _Optional[str] = ...) -> None: ...

class Unmatched(_message.Message):
    __slots__ = ("word", "instance", "side", "reason", "detail")
    WORD_FIELD_NUMBER: _ClassVar[int]
    INSTANCE_FIELD_NUMBER: _ClassVar[int]
    SIDE_FIELD_NUMBER: _ClassVar[int]
    REASON_FIELD_NUMBER: _ClassVar[int]
    DETAIL_FIELD_NUMBER: _ClassVar[int]
    word: str
    instance: int
    side: str
    reason: str
    detail: str
    def __init__(self, word: _Optional[str] = ..., instance: _Optional[int] = ..., side: _Optional[str] = ..., reason: _Optional[str] = ..., detail: _Optional[str] = ...) -> None: ...

class Plan(_message.Message):
    __slots__ = ("task_id", "robot_id", "timestamp", "frame_timestamp", "frame_sequence", "iteration", "objects", "unmatched", "done", "goal_image", "table", "last")
    TASK_ID_FIELD_NUMBER: _ClassVar[int]
    ROBOT_ID_FIELD_NUMBER: _ClassVar[int]
    TIMESTAMP_FIELD_NUMBER: _ClassVar[int]
    FRAME_TIMESTAMP_FIELD_NUMBER: _ClassVar[int]
    FRAME_SEQUENCE_FIELD_NUMBER: _ClassVar[int]
    ITERATION_FIELD_NUMBER: _ClassVar[int]
    OBJECTS_FIELD_NUMBER: _ClassVar[int]
    UNMATCHED_FIELD_NUMBER: _ClassVar[int]
    DONE_FIELD_NUMBER: _ClassVar[int]
    GOAL_IMAGE_FIELD_NUMBER: _ClassVar[int]
    TABLE_FIELD_NUMBER: _ClassVar[int]
    LAST_FIELD_NUMBER: _ClassVar[int]
    task_id: str
    robot_id: str
    timestamp: _timestamp_pb2.Timestamp
    frame_timestamp: _timestamp_pb2.Timestamp
    frame_sequence: int
    iteration: int
    objects: _containers.RepeatedCompositeFieldContainer[ObjectPlan]
    unmatched: _containers.RepeatedCompositeFieldContainer[Unmatched]
    done: bool
    goal_image: CompressedImage
    table: Pose
    last: bool
    def __init__(self, task_id: _Optional[str] = ..., robot_id: _Optional[str] = ..., timestamp: _Optional[_Union[datetime.datetime, _timestamp_pb2.Timestamp, _Mapping]] = ..., frame_timestamp: _Optional[_Union[datetime.datetime, _timestamp_pb2.Timestamp, _Mapping]] = ..., frame_sequence: _Optional[int] = ..., iteration: _Optional[int] = ..., objects: _Optional[_Iterable[_Union[ObjectPlan, _Mapping]]] = ..., unmatched: _Optional[_Iterable[_Union[Unmatched, _Mapping]]] = ..., done: _Optional[bool] = ..., goal_image: _Optional[_Union[CompressedImage, _Mapping]] = ..., table: _Optional[_Union[Pose, _Mapping]] = ..., last: _Optional[bool] = ...) -> None: ...

class Status(_message.Message):
    __slots__ = ("task_id", "robot_id", "timestamp", "state", "message", "progress", "final")
    TASK_ID_FIELD_NUMBER: _ClassVar[int]
    ROBOT_ID_FIELD_NUMBER: _ClassVar[int]
    TIMESTAMP_FIELD_NUMBER: _ClassVar[int]
    STATE_FIELD_NUMBER: _ClassVar[int]
    MESSAGE_FIELD_NUMBER: _ClassVar[int]
    PROGRESS_FIELD_NUMBER: _ClassVar[int]
    FINAL_FIELD_NUMBER: _ClassVar[int]
    task_id: str
    robot_id: str
    timestamp: _timestamp_pb2.Timestamp
    state: State
    message: str
    progress: float
    final: bool
    def __init__(self, task_id: _Optional[str] = ..., robot_id: _Optional[str] = ..., timestamp: _Optional[_Union[datetime.datetime, _timestamp_pb2.Timestamp, _Mapping]] = ..., state: _Optional[_Union[State, str]] = ..., message: _Optional[str] = ..., progress: _Optional[float] = ..., final: _Optional[bool] = ...) -> None: ...
