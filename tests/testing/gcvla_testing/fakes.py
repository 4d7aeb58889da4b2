"""Fakes of what the client's code reads from gRPC."""


class FakeRpcError:
    """What gcvla_client.errors' retry rules read of a grpc.RpcError."""

    def __init__(self, code, details):
        self._code, self._details = code, details

    def code(self):
        return self._code

    def details(self):
        return self._details
