"""RetryPolicy and the retry loop every call of the client runs.

A retry is safe: the server keeps no episode memory and the same request
(the same EpisodeState) gives the same answer on any replica (with the same
--state_key_file). Which failures are retried is errors.is_retryable's rule
(the C++ client's, client/retry_policy.h; both are tested against
tests/golden/retry_classification.json).
"""

import dataclasses
import math
import random
import time

import grpc

from . import errors


@dataclasses.dataclass
class RetryPolicy:
    """Tries in all (the first included; 1 = no retries), and the pause
    before try k (k >= 2): initial_backoff_s * multiplier^(k-2), at most
    max_backoff_s, times a random factor in [1 - jitter, 1]. The same
    defaults and limits as the C++ client's RetryPolicy."""
    max_attempts: int = 5
    initial_backoff_s: float = 0.05
    max_backoff_s: float = 1.0
    multiplier: float = 2.0
    jitter: float = 0.2

    def __post_init__(self):
        if self.max_attempts < 1:
            raise ValueError(f"max_attempts={self.max_attempts} must be >= 1 "
                             "(1 = no retries)")
        if not (self.initial_backoff_s >= 0 and self.max_backoff_s >= 0):
            raise ValueError(
                f"initial_backoff_s={self.initial_backoff_s} and "
                f"max_backoff_s={self.max_backoff_s} must be >= 0")
        if not (math.isfinite(self.multiplier) and self.multiplier >= 1):
            raise ValueError(f"multiplier={self.multiplier} must be finite "
                             "and >= 1")
        if not 0 <= self.jitter <= 1:
            raise ValueError(f"jitter={self.jitter} must be in [0, 1]")

    def backoff_s(self, attempt, unit_random=None):
        """The pause after failed try `attempt` (>= 1), before try
        attempt + 1; unit_random in [0, 1) draws the jitter (default: a
        random draw)."""
        if unit_random is None:
            unit_random = random.random()
        base = min(self.max_backoff_s,
                   self.initial_backoff_s * self.multiplier ** (attempt - 1))
        return base * (1.0 - self.jitter * unit_random)


def call_with_retries(policy, timeout, attempt):
    """Runs attempt(remaining_s) (remaining_s: seconds left of `timeout`, or
    None for no deadline) until it returns, raises a grpc.RpcError that is
    not retryable, the policy's tries are used up, or the pause before the
    next try would end at or past the deadline. -> (result, tries made);
    the last failure raises as its GcvlaError (errors.from_rpc_error)."""
    deadline = None if timeout is None else time.monotonic() + timeout
    tries = 0
    while True:
        tries += 1
        remaining = None if deadline is None else max(
            deadline - time.monotonic(), 0.0)
        try:
            return attempt(remaining), tries
        except grpc.RpcError as e:
            if not errors.is_retryable(e) or tries >= policy.max_attempts:
                raise errors.from_rpc_error(e, tries) from None
            pause = policy.backoff_s(tries)
            if deadline is not None and time.monotonic() + pause >= deadline:
                raise errors.from_rpc_error(e, tries) from None
            time.sleep(pause)
