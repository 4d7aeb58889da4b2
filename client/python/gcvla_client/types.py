"""Plain-Python views of the gcvla.v1 messages (numpy arrays for the
numeric fields), and the name <-> enum tables for the act() options, read
from the proto descriptors."""

import dataclasses
import json
from typing import Dict, List, Optional

import numpy as np

from ._stubs import policy_pb2 as pb

def enum_names(enum_descriptor):
    """{name: number} for a gcvla.v1 enum: each value's proto name without
    the enum's prefix, lower-cased (GCRF_MODE_FORCED_ON -> "forced_on"), the
    prefix being what precedes UNSPECIFIED in the name of value 0. The same
    names as the C++ CLI and JSON (proto/enum_names.h). UNSPECIFIED itself
    is not a choice."""
    zero = enum_descriptor.values_by_number[0].name
    prefix = zero[:-len("UNSPECIFIED")] if zero.endswith("UNSPECIFIED") \
        else ""
    return {v.name[len(prefix):].lower(): v.number
            for v in enum_descriptor.values if v.number != 0}


def name_of(table, number):
    """The inverse of a table from enum_names(): "unspecified" for 0, the
    decimal number for a value this client does not know."""
    for name, n in table.items():
        if n == number:
            return name
    return "unspecified" if number == 0 else str(number)


CAMERA_SLOTS = enum_names(pb.CameraSlot.DESCRIPTOR)
VIEW_NAMES = tuple(CAMERA_SLOTS)  # head, wrist_left, wrist_right
SLOT_NAMES = {v: k for k, v in CAMERA_SLOTS.items()}
IMAGE_ENCODINGS = enum_names(pb.ImageEncoding.DESCRIPTOR)
# One table per enum field of ActOptions, by field name (gcrf_mode,
# placement, reader_mode, diagnostics), and the request's priority.
OPTION_ENUMS = {f.name: enum_names(f.enum_type)
                for f in pb.ActOptions.DESCRIPTOR.fields
                if f.enum_type is not None}
PRIORITIES = enum_names(pb.Priority.DESCRIPTOR)
MODEL_VERSION_STATES = enum_names(pb.ModelVersionState.DESCRIPTOR)


@dataclasses.dataclass
class ModelInfo:
    config_name: str
    fingerprint: str
    config: dict  # the package's config.json, parsed
    config_json: str  # verbatim
    image_size: int
    resize_policy: str
    camera_slots: List[str]
    state_dim: int
    max_instruction_bytes: int
    action_horizon: int
    action_dim: int
    physical_dims: List[int]
    dim_names: List[str]
    flow_steps: int
    residual_scale_epsilon: float
    selection_margin: float
    router_threshold: float
    model_name: str = ""  # the server's name and version for it
    model_version: int = 0

    @classmethod
    def from_proto(cls, m):
        return cls(
            config_name=m.config_name, fingerprint=m.fingerprint,
            config=json.loads(m.config_json) if m.config_json else {},
            config_json=m.config_json, image_size=m.image_size,
            resize_policy=m.resize_policy,
            camera_slots=[name_of(CAMERA_SLOTS, s) for s in m.camera_slots],
            state_dim=m.state_dim,
            max_instruction_bytes=m.max_instruction_bytes,
            action_horizon=m.action_horizon, action_dim=m.action_dim,
            physical_dims=list(m.physical_dims), dim_names=list(m.dim_names),
            flow_steps=m.flow_steps,
            residual_scale_epsilon=m.residual_scale_epsilon,
            selection_margin=m.selection_margin,
            router_threshold=m.router_threshold, model_name=m.model_name,
            model_version=m.model_version)


@dataclasses.dataclass
class ModelVersionStatus:
    version: int
    state: str  # loading, warming, serving, retired, failed
    fingerprint: str
    reason: str  # why it failed
    default_version: bool  # the one new episodes get


@dataclasses.dataclass
class ModelStatus:
    name: str
    default_model: bool
    version_policy: str
    versions: List[ModelVersionStatus]

    @classmethod
    def list_from_proto(cls, response):
        return [cls(name=m.name, default_model=m.default_model,
                    version_policy=m.version_policy,
                    versions=[ModelVersionStatus(
                        version=v.version,
                        state=name_of(MODEL_VERSION_STATES, v.state),
                        fingerprint=v.fingerprint, reason=v.reason,
                        default_version=v.default_version)
                        for v in m.versions])
                for m in response.models]


@dataclasses.dataclass
class GcDiagnostics:
    slot_valid: np.ndarray  # (300,) bool
    confidence: np.ndarray  # (300,) float32
    valid_slots: int
    tokens: Optional[np.ndarray] = None  # (300,) int64, FULL only
    # view name -> (10, 10) float32 change magnitude, FULL only
    magnitude_maps: Dict[str, np.ndarray] = dataclasses.field(
        default_factory=dict)

    @classmethod
    def from_proto(cls, g):
        return cls(
            slot_valid=np.array(g.slot_valid, dtype=bool),
            confidence=np.array(g.confidence, dtype=np.float32),
            valid_slots=g.valid_slots,
            tokens=np.array(g.tokens, dtype=np.int64) if len(g.tokens) else
            None,
            magnitude_maps={name_of(CAMERA_SLOTS, m.slot):
                            np.array(m.values, np.float32).reshape(10, 10)
                            for m in g.magnitude_maps})


@dataclasses.dataclass
class GcrfDiagnostics:
    router_probability: float
    router_decision: bool  # b_t from the router alone (p >= threshold)
    intervened: bool  # b_t after the request's GCRF mode: d_t applied
    q_mu: float
    q_zero: float
    mu_selected: bool  # Q(c, mu) > Q(c, 0) + m
    correction_inf_norm: float  # ||d_t||_inf <= epsilon
    placement: str
    mode: str

    @classmethod
    def from_proto(cls, g):
        return cls(g.router_probability, g.router_decision, g.intervened,
                   g.q_mu, g.q_zero, g.mu_selected, g.correction_inf_norm,
                   name_of(OPTION_ENUMS["placement"], g.placement),
                   name_of(OPTION_ENUMS["gcrf_mode"], g.mode))


@dataclasses.dataclass
class ServerTiming:
    queue_us: int
    preprocess_us: int
    compute_us: int
    total_us: int
    batch_size: int

    @classmethod
    def from_proto(cls, t):
        return cls(t.queue_us, t.preprocess_us, t.compute_us, t.total_us,
                   t.batch_size)


@dataclasses.dataclass
class ActResult:
    """One replan. `actions` is H_A x len(physical_dims) (the physical
    columns, in dim_names order); `raw_actions` the H_A x action_dim
    transport chunk (non-physical columns are 0)."""
    episode_id: str
    step: int
    actions: np.ndarray
    raw_actions: np.ndarray
    physical_dims: List[int]
    dim_names: List[str]
    gc: Optional[GcDiagnostics]  # None at diagnostics="none"
    gcrf: Optional[GcrfDiagnostics]
    timing: ServerTiming
    model_fingerprint: str
    seed: int
    next_state: bytes  # the opaque EpisodeState blob
    latency_s: float = 0.0  # client-side, including retries
    attempts: int = 1  # tries it took (> 1 after UNAVAILABLE/overload)
    model_name: str = ""  # the model and version that answered
    model_version: int = 0

    @classmethod
    def from_proto(cls, r, latency_s=0.0, attempts=1):
        a = r.actions
        raw = np.array(a.values, dtype=np.float32).reshape(a.horizon,
                                                           a.action_dim)
        dims = list(a.physical_dims)
        return cls(
            episode_id=r.episode_id, step=r.step, actions=raw[:, dims].copy(),
            raw_actions=raw, physical_dims=dims, dim_names=list(a.dim_names),
            gc=GcDiagnostics.from_proto(r.gc) if r.HasField("gc") else None,
            gcrf=GcrfDiagnostics.from_proto(r.gcrf) if r.HasField("gcrf")
            else None,
            timing=ServerTiming.from_proto(r.timing),
            model_fingerprint=r.model_fingerprint, seed=r.seed,
            next_state=r.next_state.blob, latency_s=latency_s,
            attempts=attempts, model_name=r.model.name,
            model_version=r.model.version)
