"""numpy images -> gcvla.v1.CameraImage, raw or compressed.

RGB8 is exact and costs width*height*3 bytes on the wire; JPEG (lossy,
typically 10-20x smaller) and PNG (lossless) need Pillow (Debian
python3-pil, listed in deploy/install-deps.sh). The server decodes and
resizes to the model's image size either way; an RGB8 image already at the
model size is used as is.
"""

import io

import numpy as np

from ._stubs import policy_pb2 as pb
from .types import CAMERA_SLOTS, IMAGE_ENCODINGS

ENCODINGS = tuple(IMAGE_ENCODINGS)  # rgb8, jpeg, png


def _pil():
    try:
        from PIL import Image
    except ImportError as e:  # pragma: no cover - depends on the machine
        raise ImportError("JPEG/PNG encoding needs Pillow: apt-get install "
                          "python3-pil (deploy/install-deps.sh)") from e
    return Image


def encode_image(view, image, encoding="rgb8", jpeg_quality=90):
    """view: "head" | "wrist_left" | "wrist_right"; image: HxWx3 uint8
    array, or already-encoded JPEG/PNG bytes (sent as they are)."""
    if view not in CAMERA_SLOTS:
        raise ValueError(f"unknown camera view {view!r}; use one of "
                         f"{sorted(CAMERA_SLOTS)}")
    slot = CAMERA_SLOTS[view]
    if isinstance(image, (bytes, bytearray, memoryview)):
        data = bytes(image)
        if data[:8] == b"\x89PNG\r\n\x1a\n":
            kind = pb.IMAGE_ENCODING_PNG
        elif data[:2] == b"\xff\xd8":
            kind = pb.IMAGE_ENCODING_JPEG
        else:
            raise ValueError(f"images[{view!r}]: bytes are neither JPEG nor "
                             "PNG; pass raw pixels as an HxWx3 uint8 array")
        return pb.CameraImage(slot=slot, encoding=kind, data=data)
    a = np.asarray(image)
    if a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"images[{view!r}] must be an HxWx3 uint8 array, "
                         f"got {a.dtype} {a.shape}")
    height, width = a.shape[:2]
    if encoding == "rgb8":
        return pb.CameraImage(slot=slot, encoding=pb.IMAGE_ENCODING_RGB8,
                              width=width, height=height,
                              data=np.ascontiguousarray(a).tobytes())
    if encoding not in ENCODINGS:
        raise ValueError(f"image_encoding={encoding!r}; use one of "
                         f"{ENCODINGS}")
    buf = io.BytesIO()
    pil = _pil().fromarray(np.ascontiguousarray(a), "RGB")
    if encoding == "jpeg":
        pil.save(buf, format="JPEG", quality=int(jpeg_quality))
        kind = pb.IMAGE_ENCODING_JPEG
    else:
        pil.save(buf, format="PNG")
        kind = pb.IMAGE_ENCODING_PNG
    return pb.CameraImage(slot=slot, encoding=kind, width=width,
                          height=height, data=buf.getvalue())
