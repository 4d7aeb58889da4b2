"""The ActRequest a step sends: its options by name (checked before
anything is sent), the images encoded, and the ModelSpec of
PolicyClient(model=...)."""

import numpy as np

from ._stubs import policy_pb2 as pb
from .images import ENCODINGS, encode_image
from .types import OPTION_ENUMS, PRIORITIES, RtcOptions

# The enum options by name, each with its {name: number} table: every enum
# field of ActOptions, and the request's priority.
_OPTION_TABLES = {**OPTION_ENUMS, "priority": PRIORITIES}
OPTION_NAMES = ("seed", *_OPTION_TABLES, "image_encoding", "jpeg_quality",
                "rtc", "timeout")


def check_options(options):
    """TypeError for an unknown option, ValueError naming a bad value."""
    for key in options:
        if key not in OPTION_NAMES:
            raise TypeError(f"unknown option {key!r}; options are "
                            f"{', '.join(OPTION_NAMES)}")
    for key, table in _OPTION_TABLES.items():
        value = options.get(key)
        if value is not None and value not in table:
            raise ValueError(f"{key}={value!r}; use one of {sorted(table)}")
    encoding = options.get("image_encoding")
    if encoding is not None and encoding not in ENCODINGS:
        raise ValueError(f"image_encoding={encoding!r}; use one of "
                         f"{ENCODINGS}")
    seed = options.get("seed")
    if seed is not None and not 0 <= int(seed) < 2 ** 64:
        raise ValueError(f"seed={seed} must be in [0, 2^64)")
    RtcOptions.coerce(options.get("rtc"))  # raises naming rtc.<field>


def parse_model(model):
    """The ModelSpec for PolicyClient(model=...): None, "name",
    "name:version" or (name, version); ValueError naming `model`
    otherwise."""
    if model is None:
        return pb.ModelSpec()
    if isinstance(model, tuple):
        name, version = model
    else:
        name, _, version = str(model).partition(":")
        version = version or 0
    try:
        version = int(version)
    except ValueError:
        raise ValueError(f"model={model!r}: the version after ':' must be "
                         f"an integer") from None
    if not name or version < 0:
        raise ValueError(f"model={model!r}: expected \"name\" or "
                         f"\"name:version\" with version >= 1")
    return pb.ModelSpec(name=name, version=version)


def build_request(model_spec, episode_id, images, state, instruction="",
                  episode_state=b"", **options):
    """-> the ActRequest of one step (options as act() takes them, without
    timeout)."""
    check_options(options)
    if not images:
        raise ValueError("images: at least one camera view is required")
    encoding = options.get("image_encoding") or "rgb8"
    quality = options.get("jpeg_quality", 90)
    request = pb.ActRequest(
        episode_id=episode_id,
        observation=pb.Observation(
            instruction=instruction,
            images=[encode_image(v, img, encoding, quality)
                    for v, img in images.items()],
            state=np.asarray(state, dtype=np.float32).ravel().tolist()),
        state=pb.EpisodeState(blob=episode_state or b""),
        model=model_spec)
    o = request.options
    if options.get("seed") is not None:
        o.seed = int(options["seed"])
    for key, table in OPTION_ENUMS.items():
        if options.get(key) is not None:
            setattr(o, key, table[options[key]])
    rtc = RtcOptions.coerce(options.get("rtc"))
    if rtc is not None:
        o.rtc.CopyFrom(rtc.to_proto())
    if options.get("priority") is not None:
        request.priority = PRIORITIES[options["priority"]]
    return request
