"""The gcvla.v1 stubs the client uses: the package's own, in _proto/
(checked in; see client/python/generate_stubs.py)."""

from ._proto import policy_pb2, policy_pb2_grpc  # noqa: F401
