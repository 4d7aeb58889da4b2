"""gcvla_client: Python client for gcvla-serve (gcvla.v1.PolicyService).

    from gcvla_client import PolicyClient
    client = PolicyClient("127.0.0.1:50051")
    ep = client.episode(instruction="pick up the cube")
    result = ep.act(images={"head": rgb_uint8}, state=q)
    result.actions      # H_A x physical dims (np.float32)
    result.gcrf.intervened, result.gc.confidence, ...
"""

# The C++ project's version (CMakeLists.txt); pyproject.toml reads it here.
__version__ = "0.1.0"

from .broker import ActionChunkBroker  # noqa: F401
from .client import PolicyClient  # noqa: F401
from .realtime import (DelayTracker, MonotonicClock,  # noqa: F401
                       RealTimeChunkExecutor)
from .episode import Episode  # noqa: F401
from .errors import (Cancelled, DeadlineExceeded, FailedPrecondition,  # noqa
                     GcvlaError, Internal, InvalidArgument, NotFound,
                     PermissionDenied, ResourceExhausted, Unauthenticated,
                     Unavailable, Unimplemented)
from .images import encode_image  # noqa: F401
from .layout import ARM_DIMS, ActionLayout  # noqa: F401
from .retry import RetryPolicy  # noqa: F401
from .types import (VIEW_NAMES, ActResult, GcDiagnostics,  # noqa: F401
                    GcrfDiagnostics, ModelInfo, ModelStatus,
                    ModelVersionStatus, RtcDiagnostics, RtcOptions,
                    ServerTiming)

__all__ = [
    "ActionChunkBroker", "DelayTracker", "MonotonicClock",
    "RealTimeChunkExecutor", "Episode", "PolicyClient", "RetryPolicy",
    "Cancelled", "DeadlineExceeded", "FailedPrecondition", "GcvlaError",
    "Internal", "InvalidArgument", "NotFound", "PermissionDenied",
    "ResourceExhausted", "Unauthenticated", "Unavailable", "Unimplemented",
    "encode_image", "ARM_DIMS", "ActionLayout", "VIEW_NAMES", "ActResult",
    "GcDiagnostics",
    "GcrfDiagnostics", "ModelInfo", "ModelStatus", "ModelVersionStatus",
    "ServerTiming", "RtcOptions", "RtcDiagnostics",
]
