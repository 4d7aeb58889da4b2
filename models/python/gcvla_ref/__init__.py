"""gcvla_ref: the GC-VLA + GCRF policy in PyTorch, the reference the C++
server is checked against, and the path by which a PyTorch-trained
checkpoint becomes a servable package (export_package).

    from gcvla_ref import load_policy, Observation
    policy, package = load_policy("/tmp/tiny")
    out = policy.replan(Observation(images={"head": rgb}, state=q, seed=7))
"""

from .config import ModelConfig, ConfigError, VIEW_NAMES  # noqa: F401
from .inputs import Observation, build_batch, default_seed, noise, \
    tokenize  # noqa: F401
from .model import GcvlaPolicy  # noqa: F401
from .package import ModelPackage, PackageError, read_package, \
    write_package  # noqa: F401

__all__ = [
    "ModelConfig", "ConfigError", "VIEW_NAMES", "Observation", "build_batch",
    "default_seed", "noise", "tokenize", "GcvlaPolicy", "ModelPackage",
    "PackageError", "read_package", "write_package", "ReferencePolicy",
    "load_policy",
]


class ReferencePolicy:
    """A loaded GcvlaPolicy with a per-observation API. Not thread-safe."""

    def __init__(self, policy):
        self.model = policy.eval()
        self.config = policy.config

    def replan_batch(self, observations):
        out = self.model.act(build_batch(self.config, observations))
        return [{k: (None if v is None else v[r].numpy().copy())
                 for k, v in out.items()} for r in range(len(observations))]

    def replan(self, observation):
        """One replan: dict of numpy arrays (see GcvlaPolicy.act)."""
        return self.replan_batch([observation])[0]


def load_policy(package_dir):
    """Reads and verifies a package, builds the model and loads the weights.
    Returns (ReferencePolicy, ModelPackage)."""
    package = read_package(package_dir)
    policy = GcvlaPolicy(package.config)
    policy.load_package_tensors(package.tensors)
    return ReferencePolicy(policy), package
