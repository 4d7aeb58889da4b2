"""From one observation to the model's batched tensors, as the server does
it (server/request_decoder.cc, models/act_types.cc, models/policy_batch.cc).

- text: BOS, the UTF-8 bytes (truncated to max_tokens - 2), EOS, PAD-filled;
- images: RGB8 at image_size x image_size (preprocessing is identity at the
  model size; resizing other sizes is the server's job and not mirrored
  here), to float as x / 127.5 - 1, CHW; a missing view stays all zeros;
- x_0: per row, torch.randn((H_A, A)) from a CPU generator seeded with the
  row's seed (bit-identical to the C++ at::detail::createCPUGenerator(seed)
  + at::randn on the same libtorch);
- the default seed: the first 8 bytes (little-endian) of
  sha256(episode_id + b"\\0" + decimal step);
- real-time chunking (models/policy_batch.cc BuildRtcBatch): applied only
  with a previous chunk (the previous replan's next_previous_chunk, H_A x
  physical dims, normalized); the target Y_i = previous[s + i] for
  i < H - s on the physical dims, the prefix weights of model.
  rtc_prefix_weights, beta = max_guidance_weight or the package default
  (config.json rtc.max_guidance_weight) on GUIDED rows.
"""

import dataclasses
import hashlib
from typing import Dict, Optional, Sequence

import numpy as np
import torch

from . import model as m
from .config import TEXT_BOS, TEXT_EOS, TEXT_PAD, VIEW_NAMES

GCRF_MODES = {"router": m.GCRF_ROUTER, "off": m.GCRF_OFF,
              "forced_on": m.GCRF_FORCED_ON}
PLACEMENTS = {"all_steps": m.PLACEMENT_ALL_STEPS,
              "terminal_impulse": m.PLACEMENT_TERMINAL_IMPULSE,
              "first_step_impulse": m.PLACEMENT_FIRST_STEP_IMPULSE}
READER_MODES = {"full": m.READER_FULL, "removed": m.READER_REMOVED,
                "head_slots_only": m.READER_HEAD_SLOTS_ONLY,
                "wrist_slots_only": m.READER_WRIST_SLOTS_ONLY}
RTC_MODES = {"off": m.RTC_OFF, "guided": m.RTC_GUIDED,
             "guided_hard": m.RTC_GUIDED_HARD, "prefix": m.RTC_PREFIX}


def tokenize(text, max_tokens):
    data = text.encode("utf-8") if isinstance(text, str) else bytes(text)
    if max_tokens < 2:
        return [TEXT_PAD] * max(max_tokens, 0)
    tokens = [TEXT_BOS] + list(data[:max_tokens - 2]) + [TEXT_EOS]
    return tokens + [TEXT_PAD] * (max_tokens - len(tokens))


def default_seed(episode_id, step):
    material = episode_id.encode("utf-8") + b"\0" + str(int(step)).encode()
    return int.from_bytes(hashlib.sha256(material).digest()[:8], "little")


def noise(seed, horizon, action_dim):
    gen = torch.Generator().manual_seed(int(seed))
    return torch.randn((horizon, action_dim), generator=gen)


def image_tensor(rgb8, size):
    a = np.asarray(rgb8)
    if a.dtype != np.uint8 or a.shape != (size, size, 3):
        raise ValueError(f"image must be uint8 {size}x{size}x3 (the model "
                         f"size), got {a.dtype} {a.shape}")
    hwc = torch.from_numpy(np.ascontiguousarray(a))
    return hwc.permute(2, 0, 1).to(torch.float32) / 127.5 - 1.0


@dataclasses.dataclass
class Observation:
    images: Dict[str, np.ndarray]  # view name -> HxWx3 uint8 at model size
    state: Sequence[float]
    instruction: str = ""
    seed: int = 0
    gcrf_mode: str = "router"
    placement: str = "all_steps"
    reader_mode: str = "full"
    h_flow: Optional[Sequence[float]] = None  # None / empty at step 0
    # Real-time chunking: the mode, s, d and beta (0: the package default),
    # and the previous replan's next_previous_chunk (None at step 0: RTC is
    # then not applied).
    rtc_mode: str = "off"
    executed_steps: int = 0
    delay_steps: int = 0
    max_guidance_weight: float = 0.0
    previous_chunk: Optional[np.ndarray] = None


def build_batch(config, observations):
    c = config
    b, s = len(observations), c.image_size
    batch = {
        "images": torch.zeros(b, 3, 3, s, s),
        "view_present": torch.zeros(b, 3, dtype=torch.bool),
        "text_tokens": torch.empty(b, c.max_text_tokens, dtype=torch.int64),
        "state": torch.empty(b, c.state_dim),
        "h_flow": torch.zeros(b, c.gcrf_context_part_dim),
        "noise": torch.empty(b, c.action_horizon, c.action_dim),
        "gcrf_mode": torch.empty(b, dtype=torch.int64),
        "placement": torch.empty(b, dtype=torch.int64),
        "reader_mode": torch.empty(b, dtype=torch.int64),
    }
    for r, o in enumerate(observations):
        for name, image in o.images.items():
            v = VIEW_NAMES.index(name)
            batch["view_present"][r, v] = True
            batch["images"][r, v].copy_(image_tensor(image, s))
        batch["text_tokens"][r] = torch.tensor(
            tokenize(o.instruction, c.max_text_tokens))
        batch["state"][r] = torch.tensor(np.asarray(o.state, np.float32))
        if o.h_flow is not None and len(o.h_flow):
            batch["h_flow"][r] = torch.tensor(np.asarray(o.h_flow, np.float32))
        batch["noise"][r].copy_(noise(o.seed, c.action_horizon, c.action_dim))
        batch["gcrf_mode"][r] = GCRF_MODES[o.gcrf_mode]
        batch["placement"][r] = PLACEMENTS[o.placement]
        batch["reader_mode"][r] = READER_MODES[o.reader_mode]
    batch["rtc"] = build_rtc(c, observations)
    return batch


def build_rtc(config, observations):
    """The rows' real-time chunking tensors (see GcvlaPolicy.act)."""
    c = config
    b, h = len(observations), c.action_horizon
    rtc = {"mode": torch.full((b,), m.RTC_OFF, dtype=torch.int64),
           "target": torch.zeros(b, h, c.action_dim),
           "weight": torch.zeros(b, h),
           "prefix": torch.zeros(b, h, dtype=torch.bool),
           "overlap": torch.zeros(b, h, dtype=torch.bool),
           "max_guidance_weight": torch.zeros(b)}
    dims = list(c.physical_dims)
    for r, o in enumerate(observations):
        mode = RTC_MODES[o.rtc_mode]
        if mode == m.RTC_OFF or o.previous_chunk is None:
            continue
        s, d = o.executed_steps, o.delay_steps
        previous = torch.tensor(np.asarray(o.previous_chunk, np.float32)
                                .reshape(h, len(dims)))
        rtc["mode"][r] = mode
        rtc["target"][r, :h - s, dims] = previous[s:]
        rtc["prefix"][r, :d] = True
        rtc["overlap"][r, d:h - s] = True
        rtc["weight"][r] = torch.tensor(m.rtc_prefix_weights(mode, h, s, d))
        if mode in (m.RTC_GUIDED, m.RTC_GUIDED_HARD):
            rtc["max_guidance_weight"][r] = (
                o.max_guidance_weight or
                c.rtc_settings["max_guidance_weight"])
    return rtc
