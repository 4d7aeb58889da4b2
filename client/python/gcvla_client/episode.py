"""Episode: one episode's steps, carrying the opaque EpisodeState from each
response into the next request, over unary Act or one StreamActions stream.

    with client.episode(instruction="open the drawer") as ep:
        for _ in range(100):
            r = ep.act(images={"head": rgb}, state=q)   # r.actions: H_A x dims

A failed step is retried as a unary call is (retry.call_with_retries), with
the same EpisodeState: a streamed step on a fresh stream, which on a
balanced target goes to the next replica that is SERVING.
"""

import queue
import threading
import time
import uuid

import grpc

from . import errors
from ._stubs import policy_pb2 as pb
from .retry import call_with_retries
from .types import ActResult


class ActStream:
    """One StreamActions call: requests in, responses out, in order. A
    reader thread moves responses (or the final error) into a queue so a
    step can wait with a timeout."""

    _END = object()

    def __init__(self, stub):
        self._requests = queue.Queue()
        self._responses = queue.Queue()
        self._call = stub.StreamActions(iter(self._requests.get, self._END))
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        self.dead = False

    def _read(self):
        try:
            for response in self._call:
                self._responses.put(response)
            self._responses.put(errors.Cancelled("stream ended by the server"))
        except grpc.RpcError as e:
            self._responses.put(e)

    def send(self, request, timeout):
        if self.dead:
            raise errors.Cancelled("stream is closed")
        self._requests.put(request)
        try:
            item = self._responses.get(timeout=timeout)
        except queue.Empty:
            self.close()
            raise errors.DeadlineExceeded(
                f"no response on the stream within {timeout} s") from None
        if isinstance(item, pb.ActResponse):
            return item
        self.dead = True
        raise item

    def close(self):
        if not self.dead:
            self.dead = True
            self._requests.put(self._END)
            self._call.cancel()


class Episode:
    """One episode: carries the EpisodeState and the step between act()
    calls. Options given to client.episode() are defaults for every step;
    act(**options) overrides them for one step. Belongs to one thread at a
    time."""

    def __init__(self, client, episode_id, stream, instruction, defaults):
        self.client = client
        self.episode_id = episode_id
        self.stream = stream
        self.instruction = instruction
        self.defaults = dict(defaults)
        self.episode_state = b""
        self.step = 0  # the step the next act() answers
        self.last_result = None
        self._stream = None

    def act(self, images, state, instruction=None, **options):
        """images: {"head": HxWx3 uint8, ...}; state: state_dim floats.
        Returns ActResult; the episode state advances only on success."""
        merged = dict(self.defaults)
        merged.update(options)
        timeout = merged.pop("timeout", None)
        text = self.instruction if instruction is None else instruction
        request = self.client.build_request(self.episode_id, images, state,
                                            text, self.episode_state,
                                            **merged)
        if self.stream:
            result = self._act_streamed(request, timeout)
        else:
            result = self.client.act_request(request, timeout)
        self.episode_state = result.next_state
        self.step = result.step + 1
        self.last_result = result
        return result

    def _act_streamed(self, request, timeout):
        timeout = self.client.timeout if timeout is None else timeout
        start = time.monotonic()

        def attempt(remaining):
            if self._stream is None or self._stream.dead:
                self._stream = self.client.open_stream()
            # A stream that ended with a status is dead: a retryable
            # failure goes on a fresh stream (the state lives here).
            return self._stream.send(request, remaining)

        reply, tries = call_with_retries(self.client.retry, timeout, attempt)
        return ActResult.from_proto(reply, time.monotonic() - start, tries)

    def report_outcome(self, success, timeout=None):
        """client.report_outcome for this episode (call it before reset)."""
        self.client.report_outcome(self.episode_id, success, timeout)

    def reset(self, episode_id=None):
        """Starts a new episode (fresh state, step 0)."""
        self.close()
        self.episode_id = episode_id or uuid.uuid4().hex
        self.episode_state = b""
        self.step = 0
        self.last_result = None

    def close(self):
        if self._stream is not None:
            self._stream.close()
            self._stream = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
