"""Plain-Python views of the gcvla.v1 messages (numpy arrays for the
numeric fields), and the name <-> enum tables for the act() options, read
from the proto descriptors."""

import dataclasses
import json
import math
import numbers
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
# Real-time chunking modes (off, guided, guided_hard, prefix): the `mode` of
# the `rtc` option, which is a message (RtcOptions), not an enum field.
RTC_MODES = enum_names(pb.RtcMode.DESCRIPTOR)
MODEL_VERSION_STATES = enum_names(pb.ModelVersionState.DESCRIPTOR)


def _count(field, value):
    """A non-negative integer (bool refused: True is not a step count)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"rtc.{field}={value!r} must be an integer")
    if value < 0 or value >= 2 ** 32:
        raise ValueError(f"rtc.{field}={value} must be in [0, 2^32)")
    return int(value)


@dataclasses.dataclass(frozen=True)
class RtcOptions:
    """Real-time chunking for one step (the `rtc` option of act()):

        ep.act(images, q, rtc=RtcOptions("guided", executed_steps=5,
                                          delay_steps=2))

    mode: a name of RTC_MODES (off, guided, guided_hard, prefix);
    executed_steps (s): actions of the previous chunk executed when this
    observation was taken; delay_steps (d): actions the robot will execute
    while the request is in flight, d <= s; max_guidance_weight (beta): 0
    is the package's default. Checked here: the names, the types, d <= s
    and a finite beta >= 0 (errors name the field and quote the value);
    s <= H and d <= H - s need the model's H and are the server's
    (INVALID_ARGUMENT naming options.rtc.<field>)."""
    mode: str = "off"
    executed_steps: int = 0
    delay_steps: int = 0
    max_guidance_weight: float = 0.0

    def __post_init__(self):
        if self.mode not in RTC_MODES:
            raise ValueError(f"rtc.mode={self.mode!r}; use one of "
                             f"{sorted(RTC_MODES)}")
        s = _count("executed_steps", self.executed_steps)
        d = _count("delay_steps", self.delay_steps)
        if d > s:
            raise ValueError(f"rtc.delay_steps={d} is more than "
                             f"rtc.executed_steps={s} (the delay d must "
                             "satisfy d <= s)")
        beta = self.max_guidance_weight
        if isinstance(beta, bool) or not isinstance(beta, numbers.Real):
            raise TypeError(f"rtc.max_guidance_weight={beta!r} must be a "
                            "number")
        if not (math.isfinite(beta) and beta >= 0):
            raise ValueError(f"rtc.max_guidance_weight={beta} must be "
                             "finite and >= 0 (0: the package default)")

    @classmethod
    def coerce(cls, value):
        """An RtcOptions, a dict of its fields, or None (-> None)."""
        if value is None or isinstance(value, cls):
            return value
        if isinstance(value, dict):
            unknown = set(value) - {f.name for f in dataclasses.fields(cls)}
            if unknown:
                raise TypeError(f"rtc: unknown field(s) {sorted(unknown)}; "
                                "fields are mode, executed_steps, "
                                "delay_steps, max_guidance_weight")
            return cls(**value)
        raise TypeError(f"rtc={value!r}: give an RtcOptions or a dict of "
                        "its fields")

    def to_proto(self):
        return pb.RtcOptions(mode=RTC_MODES[self.mode],
                             executed_steps=int(self.executed_steps),
                             delay_steps=int(self.delay_steps),
                             max_guidance_weight=float(
                                 self.max_guidance_weight))


@dataclasses.dataclass
class RtcDiagnostics:
    """What real-time chunking did on one step; all zero (applied False)
    when it was off or on the episode's first step."""
    applied: bool = False
    executed_steps: int = 0  # s and d the server used
    delay_steps: int = 0
    # max over i < d, physical dims, of |answer_i - previous_{s+i}|, in
    # the units of ActResult.actions
    prefix_max_abs_error: float = 0.0
    overlap_rms_error: float = 0.0  # RMS of the same over d <= i < H - s
    guidance_weight_max: float = 0.0  # the largest w(tau) used (<= beta)

    @classmethod
    def from_proto(cls, r):
        return cls(r.applied, r.executed_steps, r.delay_steps,
                   r.prefix_max_abs_error, r.overlap_rms_error,
                   r.guidance_weight_max)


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
    precision: str = ""  # "fp32" or "bf16": what the matmuls run in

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
            model_version=m.model_version, precision=m.precision)


@dataclasses.dataclass
class ModelVersionStatus:
    version: int
    state: str  # loading, warming, serving, retired, failed
    fingerprint: str
    reason: str  # why it failed
    default_version: bool  # the one new episodes get
    precision: str = ""  # loaded versions: "fp32" or "bf16"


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
                        default_version=v.default_version,
                        precision=v.precision)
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
    rtc: RtcDiagnostics = dataclasses.field(default_factory=RtcDiagnostics)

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
            model_version=r.model.version,
            rtc=RtcDiagnostics.from_proto(r.rtc))
