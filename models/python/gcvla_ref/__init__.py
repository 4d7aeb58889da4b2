"""gcvla_ref: the GC-VLA + GCRF policy in PyTorch, the reference the C++
server is checked against, and the path by which a PyTorch-trained
checkpoint becomes a servable package (export_package).

    from gcvla_ref import load_policy, Observation
    policy, package = load_policy("/tmp/tiny")
    out = policy.replan(Observation(images={"head": rgb}, state=q, seed=7))

The modules that need numpy only (rollouts, the Stage-4 log reader; config;
package) import without torch: the names below that need torch load it on
their first use.
"""

import importlib

from .config import ModelConfig, ConfigError, VIEW_NAMES  # noqa: F401
from .package import ModelPackage, PackageError, read_package, \
    write_package  # noqa: F401

# The package's version: the C++ project's (CMakeLists.txt); pyproject.toml
# reads it here.
__version__ = "0.1.0"

# name -> the module defining it; each imports torch, so each is imported
# when the name is first read (PEP 562), not with the package.
_TORCH_NAMES = {
    "Observation": "inputs", "build_batch": "inputs",
    "default_seed": "inputs", "noise": "inputs", "tokenize": "inputs",
    "GcvlaPolicy": "model", "ReferencePolicy": "reference",
    "load_policy": "reference",
}

__all__ = [
    "ModelConfig", "ConfigError", "VIEW_NAMES", "ModelPackage",
    "PackageError", "read_package", "write_package", *_TORCH_NAMES,
]


def __getattr__(name):
    module = _TORCH_NAMES.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value
