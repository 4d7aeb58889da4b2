"""PolicyClient and Episode: the numpy API over gcvla.v1.PolicyService.

    client = PolicyClient("127.0.0.1:50051", timeout=5.0)
    with client.episode(instruction="open the drawer") as ep:
        for _ in range(100):
            r = ep.act(images={"head": rgb}, state=q)   # r.actions: H_A x dims
            ...

An Episode carries the opaque EpisodeState from each response into the
next request. Calls that fail with UNAVAILABLE or RESOURCE_EXHAUSTED, that
a proxy reset (INTERNAL "Received RST_STREAM with error code N"), or that a
shutting-down server dropped before they ran (CANCELLED "CANCELLED"), are
retried with exponential backoff (bounded attempts, and never past the
call's deadline): a retry is safe because the server keeps no episode
memory and the same request gives the same answer on any replica (with the
same --state_key_file). Other failures raise the matching GcvlaError
subclass carrying the server's message.

Several replicas (the address rules are parse_address's):

    PolicyClient(["10.0.0.11:50051", "10.0.0.12:50051"])    # or one string
    PolicyClient("10.0.0.11:50051,10.0.0.12:50051")           # with commas
    PolicyClient("dns:///gcvla-serve-headless.gcvla.svc:50051")

A list (IP literals or localhost; a host name raises ValueError pointing to
dns:///name:port) becomes the target ipv4:a:p,b:p,... (`client.target`).
A list, a dns: target and a multi-address ipv4:/ipv6: target are balanced:
round_robin over every address, per call (a stream is one call: it stays
on its replica), with grpc.health.v1 health checking, so a replica that is
not SERVING (draining on SIGTERM, or stalled) gets no new calls. A failed
call is retried with the same EpisodeState and lands on another replica:
a replica killed mid-call (UNAVAILABLE directly; behind nginx, UNAVAILABLE
"... status: 502" for a unary call, an RST_STREAM for a stream) or a
draining one (UNAVAILABLE "server is draining; ...") costs the episode no
step. One host:port keeps gRPC's default pick_first: one connection, one
replica behind a connection-level (L4) balancer.

Security (docs/SECURITY.md): tls_ca_file turns on TLS, tls_cert_file and
tls_key_file add a client certificate for mTLS, auth_token (or
auth_token_file) sends `authorization: Bearer <token>` on every call:

    client = PolicyClient("robot-policy:50051", tls_ca_file="ca.pem",
                          tls_cert_file="client.pem", tls_key_file="client.key",
                          auth_token_file="/run/secrets/gcvla_token")

Without tls_ca_file a token goes only to a loopback address (every
address of a list; gRPC local credentials, which check the peer);
elsewhere the constructor refuses it, as anyone on the path could read it.

Thread-safety: a PolicyClient may be shared by many threads (one gRPC
channel); an Episode belongs to one thread at a time.
"""

import dataclasses
import ipaddress
import json
import queue
import random
import threading
import time
import uuid

import grpc
import numpy as np

from . import errors
from ._stubs import policy_pb2 as pb
from ._stubs import policy_pb2_grpc as pb_grpc
from .images import ENCODINGS, encode_image
from .types import (OPTION_ENUMS, PRIORITIES, ActResult, ModelInfo,
                    ModelStatus)

# The enum options by name, each with its {name: number} table: every enum
# field of ActOptions, and the request's priority.
_OPTION_TABLES = {**OPTION_ENUMS, "priority": PRIORITIES}
OPTION_NAMES = ("seed", *_OPTION_TABLES, "image_encoding", "jpeg_quality",
                "timeout")


@dataclasses.dataclass
class RetryPolicy:
    """Backoff before try k (k >= 2) is initial_backoff_s * multiplier^(k-2),
    capped at max_backoff_s, times a random factor in [1 - jitter, 1]."""
    max_attempts: int = 5
    initial_backoff_s: float = 0.05
    max_backoff_s: float = 1.0
    multiplier: float = 2.0
    jitter: float = 0.2

    def __post_init__(self):
        if self.max_attempts < 1:
            raise ValueError(f"max_attempts={self.max_attempts} must be >= 1")
        if self.initial_backoff_s < 0 or self.max_backoff_s < 0:
            raise ValueError("backoff times must be >= 0")

    def backoff_s(self, attempt):
        base = min(self.max_backoff_s,
                   self.initial_backoff_s * self.multiplier ** (attempt - 1))
        return base * (1.0 - self.jitter * random.random())


def _read_file(option, path):
    try:
        with open(path, "rb") as f:
            return f.read()
    except OSError as e:
        message = f"{option} {path}: cannot read ({e.strerror})"
        raise ValueError(message) from None


def _token(auth_token, auth_token_file):
    """The bearer token, from the argument or the one word in the file."""
    if auth_token is not None and auth_token_file is not None:
        raise ValueError("auth_token and auth_token_file are both set; "
                         "give one")
    source = "auth_token"
    if auth_token_file is not None:
        source = f"auth_token_file {auth_token_file}"
        auth_token = _read_file("auth_token_file", auth_token_file).decode(
            "ascii", "replace").strip()
        if not auth_token:
            raise ValueError(f"{source}: is empty")
    if auth_token is not None and not all(
            0x21 <= ord(c) <= 0x7e for c in auth_token):
        raise ValueError(
            f"{source}: the token has a space or non-printable character; "
            "the file holds only the token, not the server's "
            "`<token> <roles>` line")
    return auth_token or None


# The target schemes gRPC resolves that an address may name (as in the C++
# client, client/channel_target.cc); anything else before a colon is a host.
_SCHEMES = ("dns:", "ipv4:", "ipv6:", "unix:", "unix-abstract:")

# Balanced targets: calls spread per call over every address (round_robin),
# and a replica whose grpc.health.v1 status is not SERVING (draining, or a
# model batch stalled) gets none.
_BALANCED_SERVICE_CONFIG = json.dumps({
    "loadBalancingConfig": [{"round_robin": {}}],
    "healthCheckConfig": {"serviceName": ""}})


def _entry_error(entry, why):
    return ValueError(f'address entry "{entry}": {why}')


def _is_ip(host, version):
    try:
        return ipaddress.ip_address(host).version == version
    except ValueError:
        return False


def _parse_entry(entry):
    """One host:port of a list -> (is_ipv6, "host:port" as gRPC's
    ipv4:/ipv6: schemes want it)."""
    if not entry:
        raise ValueError("address has an empty entry (a list is "
                         "host:port,host:port,...)")
    if entry.startswith(_SCHEMES):
        raise _entry_error(entry, "a list entry is host:port, without a "
                           "scheme")
    host, colon, port = entry.rpartition(":")
    if not colon or not host or (entry.startswith("[") and
                                 not host.endswith("]")):
        raise _entry_error(entry, "expected host:port")
    if not (port.isascii() and port.isdigit() and 1 <= int(port) <= 65535):
        raise _entry_error(entry, "the port must be 1..65535")
    port = int(port)
    if host.startswith("[") and host.endswith("]"):
        if _is_ip(host[1:-1], 6):
            return True, f"{host}:{port}"
    elif ":" in host:
        raise _entry_error(entry, "an IPv6 literal needs brackets "
                           "([::1]:50051)")
    elif host == "localhost":
        return False, f"127.0.0.1:{port}"
    elif _is_ip(host, 4):
        return False, f"{host}:{port}"
    raise _entry_error(
        entry, "a list takes IP literals ([v6] bracketed) or localhost; for "
        f"a host name use dns:///{entry}, which balances over every address "
        "the name resolves to (a Kubernetes headless Service)")


def parse_address(address):
    """What PolicyClient(address=...) gives gRPC -> (target, balanced).
    The same rules as the C++ client's (client/channel_target.h):

    - A target with a scheme ("dns:///name:port", "ipv4:...", "ipv6:...",
      "unix:...") goes to gRPC as is; "dns:" targets and multi-address
      "ipv4:"/"ipv6:" ones (with a comma) are balanced. A dns: target
      balances over every address the name resolves to (a Kubernetes
      headless Service) and follows them as they change.
    - A list/tuple of host:port strings, or one string with two or more
      comma-separated host:port entries: each host an IPv4 literal, a
      bracketed IPv6 literal or localhost (127.0.0.1), all of one family;
      they become one "ipv4:"/"ipv6:" target, balanced.
    - Otherwise one host:port, as is: gRPC's default pick_first.

    ValueError quoting the entry at fault; TypeError for what is neither a
    string nor a list of strings."""
    if isinstance(address, (list, tuple)):
        if not address:
            raise ValueError("address must not be empty")
        for entry in address:
            if not isinstance(entry, str):
                raise TypeError("address: a list holds host:port strings, "
                                f"not {type(entry).__name__}")
        entries = list(address)
    elif isinstance(address, str):
        if not address.strip():
            raise ValueError("address must not be empty")
        if address.startswith(_SCHEMES):
            balanced = address.startswith("dns:") or (
                address.startswith(("ipv4:", "ipv6:")) and "," in address)
            return address, balanced
        if "," not in address:
            return address, False
        entries = address.split(",")
    else:
        raise TypeError("address is a host:port string or a list of them, "
                        f"not {type(address).__name__}")
    host_ports, first_ipv6 = [], None
    for raw in entries:
        ipv6, host_port = _parse_entry(raw.strip())
        if first_ipv6 is None:
            first_ipv6 = ipv6
        elif ipv6 != first_ipv6:
            raise _entry_error(raw.strip(), "a list is all IPv4 or all "
                               "IPv6; mixed families need a dns:/// name")
        host_ports.append(host_port)
    scheme = "ipv6:" if first_ipv6 else "ipv4:"
    return scheme + ",".join(host_ports), True


def _target_hosts(target):
    """The hosts a gRPC target names (each address of a multi-address
    target); None where it names none (unix:)."""
    if target.startswith("unix:"):
        return None
    if target.startswith("dns:"):
        target = target[len("dns:"):]
        if target.startswith("//"):  # dns://authority/name:port
            target = target[2:].partition("/")[2]
        entries = [target]
    elif target.startswith(("ipv4:", "ipv6:")):
        entries = target[len("ipv4:"):].split(",")
    else:
        entries = [target]
    hosts = []
    for entry in entries:
        if entry.startswith("["):
            hosts.append(entry[1:].partition("]")[0])
        else:
            hosts.append(entry.rsplit(":", 1)[0] if ":" in entry else entry)
    return hosts


def _is_loopback(target):
    """Every host of a gRPC target is a loopback address or localhost."""
    hosts = _target_hosts(target)
    return bool(hosts) and all(
        host == "localhost" or host.startswith("127.") or host == "::1"
        for host in hosts)


def _channel_credentials(target, tls_ca_file, tls_cert_file, tls_key_file,
                         token):
    """grpc.ChannelCredentials for the options, or None for plaintext."""
    if (tls_cert_file is None) != (tls_key_file is None):
        given, missing = (("tls_cert_file", "tls_key_file")
                          if tls_key_file is None else
                          ("tls_key_file", "tls_cert_file"))
        raise ValueError(f"{given} is set but {missing} is empty: a client "
                         "certificate needs its key")
    if tls_cert_file is not None and tls_ca_file is None:
        raise ValueError("tls_cert_file needs tls_ca_file: a client "
                         "certificate is only sent over TLS")
    if tls_ca_file is not None:
        credentials = grpc.ssl_channel_credentials(
            root_certificates=_read_file("tls_ca_file", tls_ca_file),
            private_key=(None if tls_key_file is None else
                         _read_file("tls_key_file", tls_key_file)),
            certificate_chain=(None if tls_cert_file is None else
                               _read_file("tls_cert_file", tls_cert_file)))
    elif token is not None:
        if not _is_loopback(target):
            raise ValueError(
                "a bearer token without tls_ca_file is sent only to a "
                f"loopback address, not to {target!r}: over plaintext "
                "anyone on the path can read it")
        credentials = grpc.local_channel_credentials(
            grpc.LocalConnectionType.LOCAL_TCP)
    else:
        return None
    if token is None:
        return credentials
    return grpc.composite_channel_credentials(
        credentials, grpc.access_token_call_credentials(token))


def parse_model(model):
    """The ModelSpec for PolicyClient(model=...): None, "name",
    "name:version" or (name, version); ValueError naming `model`
    otherwise."""
    if model is None:
        return pb.ModelSpec()
    if isinstance(model, tuple):
        name, version = model
    else:
        name, _, version = str(model).partition(":")
        version = version or 0
    try:
        version = int(version)
    except ValueError:
        raise ValueError(f"model={model!r}: the version after ':' must be "
                         f"an integer") from None
    if not name or version < 0:
        raise ValueError(f"model={model!r}: expected \"name\" or "
                         f"\"name:version\" with version >= 1")
    return pb.ModelSpec(name=name, version=version)


def _check_options(options):
    for key in options:
        if key not in OPTION_NAMES:
            raise TypeError(f"unknown option {key!r}; options are "
                            f"{', '.join(OPTION_NAMES)}")
    for key, table in _OPTION_TABLES.items():
        value = options.get(key)
        if value is not None and value not in table:
            raise ValueError(f"{key}={value!r}; use one of {sorted(table)}")
    encoding = options.get("image_encoding")
    if encoding is not None and encoding not in ENCODINGS:
        raise ValueError(f"image_encoding={encoding!r}; use one of "
                         f"{ENCODINGS}")
    seed = options.get("seed")
    if seed is not None and not 0 <= int(seed) < 2 ** 64:
        raise ValueError(f"seed={seed} must be in [0, 2^64)")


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
        localhost), balanced per call (parse_address has the rules).
        timeout: default per-call deadline in seconds (retries included);
        retry: a RetryPolicy (RetryPolicy(max_attempts=1) disables it).
        tls_ca_file: PEM CA that signed the server's certificate (TLS);
        tls_cert_file, tls_key_file: PEM client certificate and key (mTLS);
        auth_token or auth_token_file (holding only the token): sent as
        `authorization: Bearer <token>`. model: which served model every
        request and model_info() ask for, "name" or "name:version" (a
        server with --model_repository serves several); None: the
        server's default model, on the version it serves new episodes on.
        The files are read here; a file
        that cannot be read, an address that breaks the rules or a
        combination that cannot work raises ValueError naming the argument
        or the entry."""
        self.address = address
        self.timeout = timeout
        self.retry = retry or RetryPolicy()
        self.model_spec = parse_model(model)
        token = _token(auth_token, auth_token_file)
        security = (tls_ca_file, tls_cert_file, tls_key_file, token)
        if channel is not None:
            if any(x is not None for x in security):
                raise ValueError("channel is given: its credentials are its "
                                 "own; leave the tls_* and auth_token "
                                 "arguments unset")
            self._target = None
            self._channel = channel
        else:
            self._target, balanced = parse_address(address)
            options = [("grpc.max_send_message_length", max_message_bytes),
                       ("grpc.max_receive_message_length", max_message_bytes)]
            if balanced:
                options.append(("grpc.service_config",
                                _BALANCED_SERVICE_CONFIG))
            credentials = _channel_credentials(self._target, *security)
            if credentials is None:
                self._channel = grpc.insecure_channel(self._target,
                                                      options=options)
            else:
                self._channel = grpc.secure_channel(self._target, credentials,
                                                    options=options)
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

    def _call_with_retry(self, method, request, timeout):
        timeout = self.timeout if timeout is None else timeout
        deadline = None if timeout is None else time.monotonic() + timeout
        attempt = 0
        while True:
            attempt += 1
            remaining = None if deadline is None else max(
                deadline - time.monotonic(), 0.0)
            try:
                return method(request, timeout=remaining), attempt
            except grpc.RpcError as e:
                if (not errors.is_retryable(e) or
                        attempt >= self.retry.max_attempts):
                    raise errors.from_rpc_error(e, attempt) from None
                pause = self.retry.backoff_s(attempt)
                if deadline is not None and (
                        time.monotonic() + pause >= deadline):
                    raise errors.from_rpc_error(e, attempt) from None
                time.sleep(pause)

    def model_info(self, refresh=False, timeout=None):
        """ModelInfo of the served model (cached after the first call)."""
        with self._info_lock:
            if self._info is None or refresh:
                reply, _ = self._call_with_retry(
                    self._stub.GetModelInfo,
                    pb.GetModelInfoRequest(model=self.model_spec), timeout)
                self._info = ModelInfo.from_proto(reply)
            return self._info

    def build_request(self, episode_id, images, state, instruction="",
                      episode_state=b"", **options):
        """The ActRequest act() would send (for inspection or a custom
        transport)."""
        _check_options(options)
        if not images:
            raise ValueError("images: at least one camera view is required")
        encoding = options.get("image_encoding") or "rgb8"
        quality = options.get("jpeg_quality", 90)
        request = pb.ActRequest(
            episode_id=episode_id,
            observation=pb.Observation(
                instruction=instruction,
                images=[encode_image(v, img, encoding, quality)
                        for v, img in images.items()],
                state=np.asarray(state, dtype=np.float32).ravel().tolist()),
            state=pb.EpisodeState(blob=episode_state or b""),
            model=self.model_spec)
        o = request.options
        if options.get("seed") is not None:
            o.seed = int(options["seed"])
        for key, table in OPTION_ENUMS.items():
            if options.get(key) is not None:
                setattr(o, key, table[options[key]])
        if options.get("priority") is not None:
            request.priority = PRIORITIES[options["priority"]]
        return request

    def act_request(self, request, timeout=None):
        """One unary Act with retries -> ActResult."""
        start = time.monotonic()
        reply, attempts = self._call_with_retry(self._stub.Act, request,
                                                timeout)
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
        _check_options(default_options)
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
        self._call_with_retry(self._stub.ReportOutcome, request, timeout)

    def list_models(self, timeout=None):
        """Every served model with its versions and their states, as
        ModelStatus."""
        reply, _ = self._call_with_retry(self._stub.ListModels,
                                         pb.ListModelsRequest(), timeout)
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

    def _open_stream(self):
        return _ActStream(self._stub)


class _ActStream:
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
    act(**options) overrides them for one step."""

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
        attempt = 0
        while True:
            attempt += 1
            if self._stream is None or self._stream.dead:
                # On a balanced target a new stream goes to the next
                # replica that is SERVING.
                self._stream = self.client._open_stream()
            remaining = None if timeout is None else max(
                timeout - (time.monotonic() - start), 0.0)
            try:
                reply = self._stream.send(request, remaining)
                return ActResult.from_proto(reply, time.monotonic() - start,
                                            attempt)
            except grpc.RpcError as e:
                # The stream ended with this status; the state lives here,
                # so a retryable failure can go on a fresh stream.
                if (not errors.is_retryable(e) or
                        attempt >= self.client.retry.max_attempts):
                    raise errors.from_rpc_error(e, attempt) from None
                pause = self.client.retry.backoff_s(attempt)
                if (timeout is not None and
                        time.monotonic() + pause - start >= timeout):
                    raise errors.from_rpc_error(e, attempt) from None
                time.sleep(pause)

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
