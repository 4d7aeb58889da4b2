"""ReferencePolicy and load_policy: a package read from disk as a GcvlaPolicy
with a per-observation API."""

from .inputs import build_batch
from .model import GcvlaPolicy
from .package import read_package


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
