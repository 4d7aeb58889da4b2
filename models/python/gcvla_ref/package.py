"""Model packages on disk: config.json + model.safetensors + manifest.json.

The manifest records each file's byte size and sha256; the model
fingerprint is "sha256:" + the sha256 of manifest.json's bytes. Reading
verifies sizes and checksums before parsing (as models/package/
model_package.cc does); writing is byte-identical to the C++ writer, so a
package exported from PyTorch with the weights `gcvla-model init` made has
the same fingerprint.
"""

import dataclasses
import hashlib
import json
import os
from typing import Dict

import numpy as np

from . import safetensors_np
from .canonical_json import dumps_indented
from .config import ModelConfig

CONFIG_FILE = "config.json"
WEIGHTS_FILE = "model.safetensors"
MANIFEST_FILE = "manifest.json"
_MANIFEST_FORMAT = "gcvla-package"
_MANIFEST_VERSION = 1


class PackageError(ValueError):
    """A package the server would refuse; the message names the file."""


@dataclasses.dataclass
class ModelPackage:
    dir: str
    config: ModelConfig
    config_text: str
    tensors: Dict[str, np.ndarray]  # F32, read-only
    metadata: Dict[str, str]
    fingerprint: str


def _sha256(data):
    return hashlib.sha256(data).hexdigest()


def _read(path, label):
    try:
        with open(path, "rb") as f:
            return f.read()
    except OSError as e:
        raise PackageError(f"{label}: cannot read {path}: {e.strerror}")


def _parse_manifest(text):
    def bad(what):
        raise PackageError(f"{MANIFEST_FILE}: {what}")
    try:
        manifest = json.loads(text)
    except ValueError:
        bad("not valid JSON")
    if not isinstance(manifest, dict):
        bad("not a JSON object")
    for key in manifest:
        if key not in ("format", "version", "files"):
            bad(f"unknown key '{key}'")
    if manifest.get("format") != _MANIFEST_FORMAT:
        bad(f'format must be "{_MANIFEST_FORMAT}"')
    if manifest.get("version") != _MANIFEST_VERSION:
        bad(f"version must be {_MANIFEST_VERSION}")
    files = manifest.get("files")
    if not isinstance(files, dict) or set(files) != {CONFIG_FILE,
                                                     WEIGHTS_FILE}:
        bad(f"files must list exactly {CONFIG_FILE} and {WEIGHTS_FILE}")
    for name, entry in files.items():
        if (not isinstance(entry, dict) or set(entry) != {"bytes", "sha256"}
                or not isinstance(entry["bytes"], int) or entry["bytes"] < 0
                or not isinstance(entry["sha256"], str)
                or len(entry["sha256"]) != 64
                or entry["sha256"].strip("0123456789abcdef")):
            bad(f'files.{name} must be {{"bytes": N, "sha256": hex}}')
    return files


def _read_verified(directory, name, entry):
    data = _read(os.path.join(directory, name), name)
    if len(data) < entry["bytes"]:
        raise PackageError(f"{name} is truncated: {len(data)} bytes, "
                           f"manifest records {entry['bytes']}")
    if len(data) > entry["bytes"]:
        raise PackageError(f"{name} has {len(data)} bytes, manifest records "
                           f"{entry['bytes']}")
    digest = _sha256(data)
    if digest != entry["sha256"]:
        raise PackageError(f"checksum mismatch for {name}: manifest sha256 "
                           f"{entry['sha256']}, file sha256 {digest}")
    return data


def read_package(directory):
    """Reads and verifies a package directory (sizes, sha256, config,
    safetensors layout). Tensor names/shapes are checked by the model."""
    manifest_bytes = _read(os.path.join(directory, MANIFEST_FILE),
                           MANIFEST_FILE)
    files = _parse_manifest(manifest_bytes)
    config_bytes = _read_verified(directory, CONFIG_FILE, files[CONFIG_FILE])
    weights_bytes = _read_verified(directory, WEIGHTS_FILE,
                                   files[WEIGHTS_FILE])
    config_text = config_bytes.decode("utf-8")
    config = ModelConfig.from_json_text(config_text)
    try:
        tensors, metadata = safetensors_np.parse(weights_bytes, WEIGHTS_FILE)
    except safetensors_np.SafetensorsError as e:
        raise PackageError(str(e))
    return ModelPackage(directory, config, config_text, tensors, metadata,
                        "sha256:" + _sha256(manifest_bytes))


def manifest_json(config_bytes, weights_bytes):
    manifest = {
        "format": _MANIFEST_FORMAT,
        "version": _MANIFEST_VERSION,
        "files": {
            CONFIG_FILE: {"bytes": len(config_bytes),
                          "sha256": _sha256(config_bytes)},
            WEIGHTS_FILE: {"bytes": len(weights_bytes),
                           "sha256": _sha256(weights_bytes)},
        },
    }
    return dumps_indented(manifest, 2) + "\n"


def _write_atomically(path, data):
    tmp = path + ".tmp"
    with open(tmp, "wb") as f:
        f.write(data)
    os.replace(tmp, path)


def write_package(directory, config, tensors, dtypes=None):
    """Writes config.json (canonical), model.safetensors (metadata
    {"format": "gcvla", "config_name": name}) and manifest.json, the manifest
    last; returns the fingerprint. `tensors`: name -> float32 array, stored
    as dtypes.get(name, "F32") ("F32", "BF16" or "F16")."""
    dtypes = dtypes or {}
    for name, value in tensors.items():
        array = np.asarray(value)
        if array.dtype != np.float32:
            raise PackageError(f"tensor '{name}' has dtype {array.dtype}, "
                               "expected float32")
        if not np.isfinite(array).all():
            raise PackageError(f"tensor '{name}' has a non-finite value")
        dtype = dtypes.get(name, "F32")
        if not np.isfinite(safetensors_np.round_to(array, dtype)).all():
            raise PackageError(f"tensor '{name}' has a value that overflows "
                               f"{dtype}")
    config_bytes = config.to_json().encode("utf-8")
    # Round trip through the parser: refuse what a server would refuse.
    ModelConfig.from_json_text(config_bytes.decode("utf-8"))
    try:
        weights_bytes = safetensors_np.serialize(
            tensors, {"format": "gcvla", "config_name": config.name}, dtypes)
    except safetensors_np.SafetensorsError as e:
        raise PackageError(str(e))
    manifest_bytes = manifest_json(config_bytes, weights_bytes).encode("utf-8")
    os.makedirs(directory, exist_ok=True)
    _write_atomically(os.path.join(directory, CONFIG_FILE), config_bytes)
    _write_atomically(os.path.join(directory, WEIGHTS_FILE), weights_bytes)
    _write_atomically(os.path.join(directory, MANIFEST_FILE), manifest_bytes)
    return "sha256:" + _sha256(manifest_bytes)
