"""ModelConfig: config.json of a GC-VLA package, as models/model_config.cc
reads and writes it.

`ModelConfig.from_json_dict` checks the same key sets, types and the ranges
that matter for building the modules (the C++ loader stays the authority:
`gcvla-model verify` runs every check). `to_json` writes the canonical text,
byte-identical to the C++ `ModelConfig::ToJson()`.
"""

import dataclasses
import json
from typing import List, Optional

import numpy as np

from .canonical_json import dumps_indented, shortest_float32

NUM_VIEWS = 3
VIEW_NAMES = ("head", "wrist_left", "wrist_right")
GC_GRID = 10
GC_SLOTS_PER_VIEW = GC_GRID * GC_GRID
GC_SLOTS = NUM_VIEWS * GC_SLOTS_PER_VIEW
TEXT_BOS, TEXT_EOS, TEXT_PAD, TEXT_VOCAB = 256, 257, 258, 259

# The paper's open points, as the C++ ModelConventions and this reference
# implement them (docs/ARCHITECTURE.md, "The paper's open points"): key of
# config.json's "conventions" section -> the values implemented. The section
# is required, as in model_config.cc: a package that does not say how its
# weights were trained is refused rather than assumed to match.
IMPLEMENTED_CONVENTIONS = {
    # x_0 ~ N(0, I) at tau = 0, velocity at tau_k = k / N, x_N (data) at 1.
    "flow_time": ("noise_at_0_data_at_1",),
    # v_base_bar = row mean over H_A of the masked k = 0 base velocity.
    "v_base_bar": ("mean_masked_k0_velocity",),
    # next h_flow = flow_proj([row mean of masked x_N; row mean of b_t d_t]).
    "h_flow": ("projected_mean_masked_x_N_and_mean_b_d",),
}


# config.json's optional "rtc" section (model_config.h RtcConfig): its keys
# and the defaults an absent section means.
RTC_DEFAULTS = {
    # beta, the largest guidance weight of the GUIDED modes, for a request
    # that leaves max_guidance_weight at 0; (0, 1000].
    "max_guidance_weight": 10.0,
    # Trained for training-time RTC (RTC_MODE_PREFIX), and the largest
    # delay d sampled in that training: [1, action.horizon] when trained,
    # else 0.
    "prefix_trained": False,
    "prefix_max_delay_steps": 0,
}

# section -> allowed keys; None marks a top-level scalar. Every section and
# key is required except the sections in _OPTIONAL_SECTIONS and the
# (section, key) pairs in _OPTIONAL_KEYS.
_OPTIONAL_SECTIONS = ("rtc",)
_OPTIONAL_KEYS = {("gcrf", "trained")}
_SCHEMA = {
    "name": None,
    "format_version": None,
    "conventions": tuple(IMPLEMENTED_CONVENTIONS),
    "state_dim": None,
    "image": ("size", "patch_size", "resize_policy"),
    "text": ("max_tokens",),
    "vlm": ("hidden_dim", "num_heads", "mlp_dim", "backbone_layers",
            "gc_layers"),
    "gc": ("codebook_size", "codebook_dim"),
    "reader": ("num_queries", "blocks"),
    "action_expert": ("hidden_dim", "num_heads", "mlp_dim", "layers"),
    "action": ("horizon", "dim", "physical_dims", "dim_names"),
    "flow": ("num_steps",),
    "gcrf": ("context_part_dim", "hidden_dim", "residual_scale_epsilon",
             "selection_margin", "router_threshold", "trained"),
    "normalization": ("state_mean", "state_std", "action_mean", "action_std"),
    "rtc": tuple(RTC_DEFAULTS),
}


def _conventions_json(values):
    """Compact, sorted-key JSON, as nlohmann's dump() prints it."""
    return json.dumps(values, sort_keys=True, separators=(",", ":"))


class ConfigError(ValueError):
    """A config.json the C++ loader would refuse; the message names the
    field, e.g. "config.json: vlm.num_heads=5 must divide vlm.hidden_dim=64"."""


def _fail(what):
    raise ConfigError("config.json: " + what)


def _int(section, path, key, lo, hi):
    value = section[key]
    if isinstance(value, bool) or not isinstance(value, int):
        _fail(f"{path}{key} must be an integer, got {json.dumps(value)}")
    if not lo <= value <= hi:
        _fail(f"{path}{key}={value} must be in [{lo}, {hi}]")
    return value


def _float(section, path, key):
    value = section[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        _fail(f"{path}{key} must be a finite 32-bit float, got "
              f"{json.dumps(value)}")
    f = np.float32(value)
    if not np.isfinite(f):
        _fail(f"{path}{key} must be a finite 32-bit float, got {value}")
    return float(f)


def _float_list(section, path, key, size, size_name, positive=False):
    values = section[key]
    if not isinstance(values, list):
        _fail(f"{path}{key} must be an array")
    out = [_float(dict(v=v), f"{path}{key}[{i}]", "v")
           for i, v in enumerate(values)]
    if len(out) != size:
        _fail(f"{path}{key} has {len(out)} values, expected {size_name}={size}")
    if positive and not all(v > 0 for v in out):
        _fail(f"{path}{key} values must be > 0")
    return out


def _conventions(d):
    if "conventions" not in d:
        implemented = {k: v[0] for k, v in IMPLEMENTED_CONVENTIONS.items()}
        _fail("conventions is missing: a package must state the conventions "
              "it was trained under; this server implements "
              f'"conventions": {_conventions_json(implemented)}')
    section = d["conventions"]
    if not isinstance(section, dict):
        _fail(f"conventions must be an object, got {json.dumps(section)}")
    for key in section:
        if key not in IMPLEMENTED_CONVENTIONS:
            _fail(f"unknown key conventions.{key}")
    out = {}
    for key, implemented in IMPLEMENTED_CONVENTIONS.items():
        if key not in section:
            _fail(f"conventions.{key} is missing")
        value = section[key]
        if not isinstance(value, str):
            _fail(f"conventions.{key} must be a string, got "
                  f"{json.dumps(value)}")
        if value not in implemented:
            _fail(f"conventions.{key}={json.dumps(value)} is not implemented; "
                  "this server implements " +
                  " or ".join(json.dumps(v) for v in implemented))
        out[key] = value
    return out


def _rtc(d, horizon):
    """The "rtc" section as a dict, or None when config.json has none (the
    section's keys were checked by from_json_dict)."""
    if "rtc" not in d:
        return None
    section = d["rtc"]
    weight = _float(section, "rtc.", "max_guidance_weight")
    if not 0 < weight <= 1000:
        _fail(f"rtc.max_guidance_weight={weight} must be in (0.0, 1000.0]")
    trained = section["prefix_trained"]
    if not isinstance(trained, bool):
        _fail("rtc.prefix_trained must be true or false, got "
              f"{json.dumps(trained)}")
    delay = _int(section, "rtc.", "prefix_max_delay_steps", 0, horizon)
    if trained != (delay > 0):
        _fail(f"rtc.prefix_max_delay_steps={delay} must be "
              f"{'>= 1' if trained else '0'} when rtc.prefix_trained="
              f"{json.dumps(trained)}")
    return {"max_guidance_weight": weight, "prefix_trained": trained,
            "prefix_max_delay_steps": delay}


def _increasing(path, values, limit):
    for i, v in enumerate(values):
        if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v < limit:
            _fail(f"{path}[{i}]={v} must be in [0, {limit})")
        if i and v <= values[i - 1]:
            _fail(f"{path} must be strictly increasing")
    return list(values)


@dataclasses.dataclass
class ModelConfig:
    name: str
    format_version: int
    image_size: int
    patch_size: int
    resize_policy: str
    max_text_tokens: int
    state_dim: int
    vlm_hidden_dim: int
    vlm_num_heads: int
    vlm_mlp_dim: int
    backbone_layers: int
    gc_layers: int
    gc_codebook_size: int
    gc_codebook_dim: int
    reader_num_queries: int
    reader_blocks: List[int]
    action_hidden_dim: int
    action_num_heads: int
    action_mlp_dim: int
    action_layers: int
    action_horizon: int
    action_dim: int
    physical_dims: List[int]
    dim_names: List[str]
    flow_steps: int
    flow_time: str  # conventions.*: one of IMPLEMENTED_CONVENTIONS
    v_base_bar: str
    h_flow: str
    gcrf_context_part_dim: int
    gcrf_hidden_dim: int
    residual_scale_epsilon: float  # float32 values held as doubles
    selection_margin: float
    router_threshold: float
    state_mean: List[float]
    state_std: List[float]
    action_mean: List[float]
    action_std: List[float]
    # The "rtc" section as given (keys of RTC_DEFAULTS), or None when
    # config.json has none; rtc_settings holds the values either way.
    rtc: Optional[dict] = None
    # gcrf.trained (optional, default true): false for a package whose
    # GCRF keeps its initialization; the server then serves a request that
    # leaves its GCRF mode unset with GCRF off (models/model_config.h).
    gcrf_trained: bool = True

    @property
    def rtc_settings(self):
        return dict(RTC_DEFAULTS, **(self.rtc or {}))

    @property
    def num_patches_per_view(self):
        return (self.image_size // self.patch_size) ** 2

    @property
    def gcrf_context_dim(self):
        return 3 * self.gcrf_context_part_dim

    # ---- parsing -------------------------------------------------------

    @classmethod
    def from_json_text(cls, text):
        try:
            data = json.loads(text)
        except ValueError:
            _fail("not valid JSON")
        return cls.from_json_dict(data)

    @classmethod
    def from_json_dict(cls, d):
        if not isinstance(d, dict):
            _fail("must be a JSON object")
        if d.get("format_version") != 1:
            _fail(f"format_version={d.get('format_version')} is not "
                  "supported (expected 1)")
        for key, value in d.items():
            if key not in _SCHEMA:
                _fail(f"unknown key {key}")
        for key, keys in _SCHEMA.items():
            if key == "conventions":
                continue  # read by _conventions, in the C++ loader's order
            if key not in d:
                if key in _OPTIONAL_SECTIONS:
                    continue
                _fail(f"{key} is missing")
            if keys is None:
                continue
            if not isinstance(d[key], dict):
                _fail(f"{key} must be an object")
            for sub in d[key]:
                if sub not in keys:
                    _fail(f"unknown key {key}.{sub}")
            for sub in keys:
                if sub not in d[key] and (key, sub) not in _OPTIONAL_KEYS:
                    _fail(f"{key}.{sub} is missing")
        if not isinstance(d["name"], str) or not d["name"]:
            _fail("name must be a non-empty string")
        img, vlm, ae = d["image"], d["vlm"], d["action_expert"]
        act, gcrf, norm = d["action"], d["gcrf"], d["normalization"]
        c = dict(name=d["name"], format_version=1)
        c.update(_conventions(d))
        c["image_size"] = _int(img, "image.", "size", 8, 1024)
        c["patch_size"] = _int(img, "image.", "patch_size", 2, 64)
        if c["image_size"] % c["patch_size"]:
            _fail(f"image.patch_size={c['patch_size']} must divide "
                  f"image.size={c['image_size']}")
        if img["resize_policy"] not in ("letterbox", "stretch"):
            _fail(f"image.resize_policy={json.dumps(img['resize_policy'])} "
                  "must be \"letterbox\" or \"stretch\"")
        c["resize_policy"] = img["resize_policy"]
        c["max_text_tokens"] = _int(d["text"], "text.", "max_tokens", 4, 4096)
        c["state_dim"] = _int(d, "", "state_dim", 1, 256)
        c["vlm_hidden_dim"] = _int(vlm, "vlm.", "hidden_dim", 8, 8192)
        c["vlm_num_heads"] = _int(vlm, "vlm.", "num_heads", 1, 128)
        if c["vlm_hidden_dim"] % c["vlm_num_heads"]:
            _fail(f"vlm.num_heads={c['vlm_num_heads']} must divide "
                  f"vlm.hidden_dim={c['vlm_hidden_dim']}")
        c["vlm_mlp_dim"] = _int(vlm, "vlm.", "mlp_dim", 8, 32768)
        c["backbone_layers"] = _int(vlm, "vlm.", "backbone_layers", 1, 128)
        c["gc_layers"] = _int(vlm, "vlm.", "gc_layers", 0, 128)
        c["gc_codebook_size"] = _int(d["gc"], "gc.", "codebook_size", 2, 65536)
        c["gc_codebook_dim"] = _int(d["gc"], "gc.", "codebook_dim", 0, 4096)
        c["action_hidden_dim"] = _int(ae, "action_expert.", "hidden_dim", 8,
                                      8192)
        c["action_num_heads"] = _int(ae, "action_expert.", "num_heads", 1, 128)
        if c["action_hidden_dim"] % c["action_num_heads"]:
            _fail(f"action_expert.num_heads={c['action_num_heads']} must "
                  f"divide action_expert.hidden_dim={c['action_hidden_dim']}")
        c["action_mlp_dim"] = _int(ae, "action_expert.", "mlp_dim", 8, 32768)
        c["action_layers"] = _int(ae, "action_expert.", "layers", 1, 128)
        c["reader_num_queries"] = _int(d["reader"], "reader.", "num_queries",
                                       1, 256)
        c["reader_blocks"] = _increasing("reader.blocks", d["reader"]["blocks"],
                                         c["action_layers"])
        c["action_horizon"] = _int(act, "action.", "horizon", 1, 256)
        c["action_dim"] = _int(act, "action.", "dim", 1, 256)
        if not act["physical_dims"]:
            _fail("action.physical_dims must not be empty")
        c["physical_dims"] = _increasing("action.physical_dims",
                                         act["physical_dims"], c["action_dim"])
        names = act["dim_names"]
        if (len(names) != len(c["physical_dims"]) or
                not all(isinstance(n, str) and n for n in names) or
                len(set(names)) != len(names)):
            _fail("action.dim_names must be distinct non-empty names, one per "
                  "action.physical_dims entry")
        c["dim_names"] = list(names)
        c["flow_steps"] = _int(d["flow"], "flow.", "num_steps", 1, 1000)
        c["gcrf_context_part_dim"] = _int(gcrf, "gcrf.", "context_part_dim", 1,
                                          4096)
        c["gcrf_hidden_dim"] = _int(gcrf, "gcrf.", "hidden_dim", 8, 8192)
        c["residual_scale_epsilon"] = _float(gcrf, "gcrf.",
                                             "residual_scale_epsilon")
        if not 0 < c["residual_scale_epsilon"] <= 10:
            _fail("gcrf.residual_scale_epsilon must be in (0, 10]")
        c["selection_margin"] = _float(gcrf, "gcrf.", "selection_margin")
        if not -100 <= c["selection_margin"] <= 100:
            _fail("gcrf.selection_margin must be in [-100, 100]")
        c["router_threshold"] = _float(gcrf, "gcrf.", "router_threshold")
        if not 0 <= c["router_threshold"] <= 1:
            _fail("gcrf.router_threshold must be in [0, 1]")
        sd, ad = c["state_dim"], c["action_dim"]
        n = "normalization."
        c["state_mean"] = _float_list(norm, n, "state_mean", sd, "state_dim")
        c["state_std"] = _float_list(norm, n, "state_std", sd, "state_dim",
                                     True)
        c["action_mean"] = _float_list(norm, n, "action_mean", ad,
                                       "action.dim")
        c["action_std"] = _float_list(norm, n, "action_std", ad, "action.dim",
                                      True)
        c["rtc"] = _rtc(d, c["action_horizon"])
        trained = gcrf.get("trained", True)
        if not isinstance(trained, bool):
            _fail(f"gcrf.trained must be true or false, got "
                  f"{json.dumps(trained)}")
        c["gcrf_trained"] = trained
        return cls(**c)

    # ---- writing -------------------------------------------------------

    def to_json_dict(self):
        f = shortest_float32
        out = {
            "name": self.name,
            "format_version": self.format_version,
            "conventions": {"flow_time": self.flow_time,
                            "v_base_bar": self.v_base_bar,
                            "h_flow": self.h_flow},
            "image": {"size": self.image_size, "patch_size": self.patch_size,
                      "resize_policy": self.resize_policy},
            "text": {"max_tokens": self.max_text_tokens},
            "state_dim": self.state_dim,
            "vlm": {"hidden_dim": self.vlm_hidden_dim,
                    "num_heads": self.vlm_num_heads,
                    "mlp_dim": self.vlm_mlp_dim,
                    "backbone_layers": self.backbone_layers,
                    "gc_layers": self.gc_layers},
            "gc": {"codebook_size": self.gc_codebook_size,
                   "codebook_dim": self.gc_codebook_dim},
            "reader": {"num_queries": self.reader_num_queries,
                       "blocks": list(self.reader_blocks)},
            "action_expert": {"hidden_dim": self.action_hidden_dim,
                              "num_heads": self.action_num_heads,
                              "mlp_dim": self.action_mlp_dim,
                              "layers": self.action_layers},
            "action": {"horizon": self.action_horizon, "dim": self.action_dim,
                       "physical_dims": list(self.physical_dims),
                       "dim_names": list(self.dim_names)},
            "flow": {"num_steps": self.flow_steps},
            "gcrf": {"context_part_dim": self.gcrf_context_part_dim,
                     "hidden_dim": self.gcrf_hidden_dim,
                     "residual_scale_epsilon": f(self.residual_scale_epsilon),
                     "selection_margin": f(self.selection_margin),
                     "router_threshold": f(self.router_threshold)},
            "normalization": {
                "state_mean": [f(v) for v in self.state_mean],
                "state_std": [f(v) for v in self.state_std],
                "action_mean": [f(v) for v in self.action_mean],
                "action_std": [f(v) for v in self.action_std]},
        }
        if self.rtc is not None:
            out["rtc"] = {
                "max_guidance_weight": f(self.rtc["max_guidance_weight"]),
                "prefix_trained": bool(self.rtc["prefix_trained"]),
                "prefix_max_delay_steps": int(
                    self.rtc["prefix_max_delay_steps"])}
        if not self.gcrf_trained:  # written only when false, as in C++
            out["gcrf"]["trained"] = False
        return out

    def to_json(self):
        """Canonical config.json text (== C++ ModelConfig::ToJson())."""
        return dumps_indented(self.to_json_dict(), 2) + "\n"
