"""Exceptions for gRPC status codes, each carrying the server's message.

    try:
        episode.act(...)
    except gcvla_client.InvalidArgument as e:
        print(e.message)   # "observation.state: has 3 values, expected ..."
"""

import grpc


class GcvlaError(Exception):
    """A failed call. `code` is the grpc.StatusCode, `message` the server's
    (or the client's) explanation, `attempts` how many tries were made."""

    code = grpc.StatusCode.UNKNOWN

    def __init__(self, message, code=None, attempts=1):
        super().__init__(message)
        self.message = message
        if code is not None:
            self.code = code
        self.attempts = attempts

    def __str__(self):
        return f"{self.code.name}: {self.message}"


class InvalidArgument(GcvlaError):
    code = grpc.StatusCode.INVALID_ARGUMENT


class FailedPrecondition(GcvlaError):
    """The EpisodeState belongs to another model: start a new episode."""
    code = grpc.StatusCode.FAILED_PRECONDITION


class ResourceExhausted(GcvlaError):
    """The server's queue was full (after the client's retries)."""
    code = grpc.StatusCode.RESOURCE_EXHAUSTED


class Unavailable(GcvlaError):
    """The server is draining or unreachable (after the client's retries)."""
    code = grpc.StatusCode.UNAVAILABLE


class DeadlineExceeded(GcvlaError):
    code = grpc.StatusCode.DEADLINE_EXCEEDED


class Cancelled(GcvlaError):
    code = grpc.StatusCode.CANCELLED


class NotFound(GcvlaError):
    code = grpc.StatusCode.NOT_FOUND


class Internal(GcvlaError):
    code = grpc.StatusCode.INTERNAL


class Unimplemented(GcvlaError):
    code = grpc.StatusCode.UNIMPLEMENTED


class Unauthenticated(GcvlaError):
    """No bearer token, or one the server does not know."""
    code = grpc.StatusCode.UNAUTHENTICATED


class PermissionDenied(GcvlaError):
    """The token lacks a role the call needs (client; priority for
    priority="high")."""
    code = grpc.StatusCode.PERMISSION_DENIED


_BY_CODE = {cls.code: cls for cls in (
    InvalidArgument, FailedPrecondition, ResourceExhausted, Unavailable,
    DeadlineExceeded, Cancelled, NotFound, Internal, Unimplemented,
    Unauthenticated, PermissionDenied)}

RETRYABLE = (grpc.StatusCode.UNAVAILABLE, grpc.StatusCode.RESOURCE_EXHAUSTED)

# The status gRPC makes up on the client when the peer resets the call
# (HTTP/2 RST_STREAM) instead of answering it: INTERNAL, "Received RST_STREAM
# with error code N", for most N. nginx resets a client's StreamActions
# stream this way (N = 2) when the replica behind it dies once the stream's
# first response went out, or when grpc_read_timeout ends an idle stream
# (N = 1 for client_body_timeout); directly, a dead replica gives
# UNAVAILABLE. The server's own INTERNAL answer (a model failure) arrives as
# a status with the server's message and is never retried.
_RESET_BY_PEER = "Received RST_STREAM with error code "


def is_transport_reset(error):
    """The call was reset by the peer (a proxy), not answered."""
    return (error.code() == grpc.StatusCode.INTERNAL and
            (error.details() or "").startswith(_RESET_BY_PEER))


# gRPC's RESOURCE_EXHAUSTED for a message over a size limit ("Received
# message larger than max (5242893 vs. 4194304)", "Sent message ..."): the
# same message fails the same way on every replica.
_TOO_LARGE = "message larger than max"


# The whole message of the CANCELLED gRPC core gives a call that reached a
# server whose Shutdown had begun before any handler took it
# (grpc/grpc#41785): it never ran. Behind a proxy that keeps sending a
# draining replica calls (nginx), some arrive in that window. This client
# cancels only calls it abandons, and never retries those.
_DROPPED_AT_SHUTDOWN = "CANCELLED"


def is_dropped_at_shutdown(error):
    """The call reached a shutting-down server and never ran."""
    return (error.code() == grpc.StatusCode.CANCELLED and
            error.details() == _DROPPED_AT_SHUTDOWN)


# The start of the DEADLINE_EXCEEDED a server gives a StreamActions stream
# its client left idle past --stream_idle_timeout_s: the step the client
# sends next never ran.
_IDLE_STREAM_CLOSED = "stream idle timeout: "


def is_retryable(error):
    """A grpc.RpcError the client retries: UNAVAILABLE, RESOURCE_EXHAUSTED
    (a full queue, not a message over a size limit), a stream the server
    closed as idle, a transport reset (is_transport_reset) or a call
    dropped at shutdown (is_dropped_at_shutdown)."""
    if (error.code() == grpc.StatusCode.RESOURCE_EXHAUSTED and
            _TOO_LARGE in (error.details() or "")):
        return False
    if (error.code() == grpc.StatusCode.DEADLINE_EXCEEDED and
            (error.details() or "").startswith(_IDLE_STREAM_CLOSED)):
        return True
    return (error.code() in RETRYABLE or is_transport_reset(error) or
            is_dropped_at_shutdown(error))


def from_rpc_error(error, attempts=1):
    """grpc.RpcError -> the matching GcvlaError subclass."""
    code = error.code() if hasattr(error, "code") else grpc.StatusCode.UNKNOWN
    details = error.details() if hasattr(error, "details") else str(error)
    cls = _BY_CODE.get(code, GcvlaError)
    return cls(details or "", code=code, attempts=attempts)
