"""PolicyClient: the numpy API over gcvla.v1.PolicyService.

    client = PolicyClient("127.0.0.1:50051", timeout=5.0)
    with client.episode(instruction="open the drawer") as ep:
        r = ep.act(images={"head": rgb}, state=q)   # r.actions: H_A x dims

Where the concerns live: the address, balancing and credentials in
channel.py; RetryPolicy and the retry loop in retry.py (which failures are
retried: errors.is_retryable); Episode and its stream in episode.py; the
request's options in request.py; the results (ActResult, ModelInfo, ...) in
types.py.

Calls that fail with UNAVAILABLE or RESOURCE_EXHAUSTED, that a proxy reset
(INTERNAL "Received RST_STREAM with error code N"), or that a
shutting-down server dropped before they ran (CANCELLED "CANCELLED"), are
retried with exponential backoff (bounded attempts, and never past the
call's deadline), with the same EpisodeState: a replica killed mid-call
(UNAVAILABLE directly; behind nginx, UNAVAILABLE "... status: 502" for a
unary call, an RST_STREAM for a stream) or a draining one (UNAVAILABLE
"server is draining; ...") costs the episode no step. Other failures raise
the matching GcvlaError subclass carrying the server's message.

Thread-safety: a PolicyClient may be shared by many threads (one gRPC
channel); an Episode belongs to one thread at a time.
"""

import threading
import time
import uuid

import grpc

from . import errors
from ._stubs import policy_pb2 as pb
from ._stubs import policy_pb2_grpc as pb_grpc
from .channel import open_channel, read_token
from .episode import ActStream, Episode
from .request import build_request, check_options, parse_model
from .retry import RetryPolicy, call_with_retries
from .types import ActResult, ModelInfo, ModelStatus


class PolicyClient:
    """A connection to gcvla_server replicas (or a load balancer in
    front)."""

    def __init__(self, address="127.0.0.1:50051", timeout=10.0, retry=None,
                 max_message_bytes=16 << 20, channel=None, tls_ca_file=None,
                 tls_cert_file=None, tls_key_file=None, auth_token=None,
                 auth_token_file=None, model=None):
        """address: host:port; a gRPC target with a scheme (dns:///name:port
        balances over every address of the name); or several replicas, as a
        list of host:port or one comma-separated string (IP literals or
        localhost), balanced per call (channel.parse_address has the
        rules). timeout: default per-call deadline in seconds (retries
        included); retry: a RetryPolicy (RetryPolicy(max_attempts=1)
        disables it). tls_ca_file: PEM CA that signed the server's
        certificate (TLS); tls_cert_file, tls_key_file: PEM client
        certificate and key (mTLS); auth_token or auth_token_file (holding
        only the token): sent as `authorization: Bearer <token>`. model:
        which served model every request and model_info() ask for, "name"
        or "name:version" (a server with --model_repository serves
        several); None: the server's default model, on the version it
        serves new episodes on. The files are read here; a file that cannot
        be read, an address that breaks the rules or a combination that
        cannot work raises ValueError naming the argument or the entry."""
        self.address = address
        self.timeout = timeout
        self.retry = retry or RetryPolicy()
        self.model_spec = parse_model(model)
        token = read_token(auth_token, auth_token_file)
        security = (tls_ca_file, tls_cert_file, tls_key_file, token)
        if channel is not None:
            if any(x is not None for x in security):
                raise ValueError("channel is given: its credentials are its "
                                 "own; leave the tls_* and auth_token "
                                 "arguments unset")
            self._target = None
            self._channel = channel
        else:
            self._channel, self._target = open_channel(
                address, max_message_bytes, *security)
        self._stub = pb_grpc.PolicyServiceStub(self._channel)
        self._info = None
        self._info_lock = threading.Lock()

    @property
    def target(self):
        """The target given to gRPC (ipv4:a:p,b:p for a list); None when
        the client was given a channel."""
        return self._target

    def close(self):
        self._channel.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # ---- unary calls ---------------------------------------------------

    def _call(self, method, request, timeout):
        """One unary call with retries -> (reply, tries made)."""
        return call_with_retries(
            self.retry, self.timeout if timeout is None else timeout,
            lambda remaining: method(request, timeout=remaining))

    def model_info(self, refresh=False, timeout=None):
        """ModelInfo of the served model (cached after the first call)."""
        with self._info_lock:
            if self._info is None or refresh:
                reply, _ = self._call(
                    self._stub.GetModelInfo,
                    pb.GetModelInfoRequest(model=self.model_spec), timeout)
                self._info = ModelInfo.from_proto(reply)
            return self._info

    def build_request(self, episode_id, images, state, instruction="",
                      episode_state=b"", **options):
        """The ActRequest act() would send (for inspection or a custom
        transport)."""
        return build_request(self.model_spec, episode_id, images, state,
                             instruction, episode_state, **options)

    def act_request(self, request, timeout=None):
        """One unary Act with retries -> ActResult."""
        start = time.monotonic()
        reply, attempts = self._call(self._stub.Act, request, timeout)
        return ActResult.from_proto(reply, time.monotonic() - start,
                                    attempts)

    def act(self, episode_id, images, state, instruction="", episode_state=b"",
            **options):
        """Stateless form: you carry result.next_state yourself."""
        timeout = options.pop("timeout", None)
        request = self.build_request(episode_id, images, state, instruction,
                                     episode_state, **options)
        return self.act_request(request, timeout)

    def episode(self, episode_id=None, stream=False, instruction="",
                **default_options):
        """A new Episode (episode_id defaults to a random one). With
        stream=True its steps go over one StreamActions stream."""
        check_options(default_options)
        return Episode(self, episode_id or uuid.uuid4().hex, stream,
                       instruction, default_options)

    def report_outcome(self, episode_id, success, timeout=None):
        """Labels a finished episode in the server's rollout log (Stage 4:
        gcvla_server --rollout_log_dir): its logged steps take this label
        when the GCRF is trained from the log; reporting again replaces it.
        FailedPrecondition when the server writes no log. With several
        replicas the outcome lands in one replica's log and the steps in
        all of theirs: give them one directory, or merge the directories
        before training (models/python/README.md)."""
        request = pb.ReportOutcomeRequest(episode_id=episode_id,
                                          success=bool(success))
        self._call(self._stub.ReportOutcome, request, timeout)

    def list_models(self, timeout=None):
        """Every served model with its versions and their states, as
        ModelStatus."""
        reply, _ = self._call(self._stub.ListModels, pb.ListModelsRequest(),
                              timeout)
        return ModelStatus.list_from_proto(reply)

    def reload_models(self, timeout=None):
        """Makes a --model_repository server scan its repository now
        (loading, warming and switching in new versions, retiring the
        ones no longer selected) and returns the states after it. Needs
        the admin role when the server checks tokens. Not retried: a
        reload is not idempotent under a changing repository."""
        try:
            reply = self._stub.ReloadModels(
                pb.ReloadModelsRequest(),
                timeout=self.timeout if timeout is None else timeout)
        except grpc.RpcError as e:
            raise errors.from_rpc_error(e, 1) from None
        return ModelStatus.list_from_proto(reply)

    def open_stream(self):
        """A new StreamActions call (an Episode's streamed steps)."""
        return ActStream(self._stub)
