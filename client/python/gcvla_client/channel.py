"""The gRPC channel a PolicyClient talks over: what its address becomes
(parse_address), whether a bearer token may go there (is_loopback_target),
and the credentials.

The address rules are the C++ client's (client/channel_target.h); both are
tested against tests/golden/address_parsing.json:

    PolicyClient("10.0.0.11:50051")                           # pick_first
    PolicyClient(["10.0.0.11:50051", "10.0.0.12:50051"])    # or one string
    PolicyClient("10.0.0.11:50051,10.0.0.12:50051")           # with commas
    PolicyClient("dns:///gcvla-serve-headless.gcvla.svc:50051")

A list (IP literals or localhost; a host name raises ValueError pointing to
dns:///name:port) becomes the target ipv4:a:p,b:p,... (`client.target`).
A list, a dns: target and a multi-address ipv4:/ipv6: target are balanced:
round_robin over every address, per call (a stream is one call: it stays
on its replica), with grpc.health.v1 health checking, so a replica that is
not SERVING (draining on SIGTERM, or stalled) gets no new calls. One
host:port keeps gRPC's default pick_first: one connection, one replica
behind a connection-level (L4) balancer.

Security (docs/SECURITY.md): tls_ca_file turns on TLS, tls_cert_file and
tls_key_file add a client certificate for mTLS, a bearer token is sent as
`authorization: Bearer <token>` on every call. Without tls_ca_file a token
goes only to a loopback target (every address of a list; gRPC local
credentials, which check the peer); elsewhere it is refused, as anyone on
the path could read it.
"""

import ipaddress
import json

import grpc

# The target schemes gRPC resolves that an address may name; anything else
# before a colon is a host.
_SCHEMES = ("dns:", "ipv4:", "ipv6:", "unix:", "unix-abstract:")

# What is stripped around an address and its entries: ASCII whitespace, as
# absl::StripAsciiWhitespace in the C++ client (str.strip() would also take
# Unicode spaces).
_WHITESPACE = " \t\n\v\f\r"

# Balanced targets: calls spread per call over every address (round_robin),
# and a replica whose grpc.health.v1 status is not SERVING (draining, or a
# model batch stalled) gets none.
BALANCED_SERVICE_CONFIG = json.dumps({
    "loadBalancingConfig": [{"round_robin": {}}],
    "healthCheckConfig": {"serviceName": ""}})


def _entry_error(entry, why):
    return ValueError(f'address entry "{entry}": {why}')


def _ip_version(host):
    """4 or 6 for an IP literal as inet_pton reads it, else None (no IPv6
    zone: "fe80::1%eth0" is not a literal here, as in the C++ client)."""
    if "%" in host:
        return None
    try:
        return ipaddress.ip_address(host).version
    except ValueError:
        return None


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
        if _ip_version(host[1:-1]) == 6:
            return True, f"{host}:{port}"
    elif ":" in host:
        raise _entry_error(entry, "an IPv6 literal needs brackets "
                           "([::1]:50051)")
    elif host == "localhost":
        return False, f"127.0.0.1:{port}"
    elif _ip_version(host) == 4:
        return False, f"{host}:{port}"
    raise _entry_error(
        entry, "a list takes IP literals ([v6] bracketed) or localhost; for "
        f"a host name use dns:///{entry}, which balances over every address "
        "the name resolves to (a Kubernetes headless Service)")


def parse_address(address):
    """What PolicyClient(address=...) gives gRPC -> (target, balanced):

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
        if not address.strip(_WHITESPACE):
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
        entry = raw.strip(_WHITESPACE)
        ipv6, host_port = _parse_entry(entry)
        if first_ipv6 is None:
            first_ipv6 = ipv6
        elif ipv6 != first_ipv6:
            raise _entry_error(entry, "a list is all IPv4 or all "
                               "IPv6; mixed families need a dns:/// name")
        host_ports.append(host_port)
    scheme = "ipv6:" if first_ipv6 else "ipv4:"
    return scheme + ",".join(host_ports), True


def _host_of(entry):
    """The host of "host:port", "[v6]:port" or "[v6]"; a bare "::1" or a
    host without a port is all host."""
    if entry.startswith("["):
        end = entry.find("]")
        return entry[1:end] if end > 0 else ""
    if entry.count(":") == 1:
        return entry.partition(":")[0]
    return entry


def _is_loopback_host(host):
    """localhost, an IPv4 literal in 127.0.0.0/8 or the IPv6 literal ::1
    (a name that merely starts with "127." is not)."""
    if host == "localhost":
        return True
    version = _ip_version(host)
    if version == 4:
        return ipaddress.IPv4Address(host).is_loopback
    return version == 6 and ipaddress.IPv6Address(host) == \
        ipaddress.IPv6Address("::1")


def is_loopback_target(target):
    """Every address of a gRPC target (as parse_address gives it, or one
    host:port) is a loopback address or localhost; a unix: target is not
    (the token would go over local TCP credentials)."""
    for scheme in _SCHEMES:
        if target.startswith(scheme):
            if scheme not in ("dns:", "ipv4:", "ipv6:"):
                return False
            target = target[len(scheme):]
            # dns:[//authority/]host:port
            target = target[target.rfind("/") + 1:]
            break
    if not target:
        return False
    return all(_is_loopback_host(_host_of(entry.strip(_WHITESPACE)))
               for entry in target.split(","))


def _read_file(option, path):
    try:
        with open(path, "rb") as f:
            return f.read()
    except OSError as e:
        raise ValueError(f"{option} {path}: cannot read ({e.strerror})") \
            from None


def read_token(auth_token, auth_token_file):
    """The bearer token, from the argument or the one word in the file;
    None for neither."""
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


def _credentials(target, tls_ca_file, tls_cert_file, tls_key_file, token):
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
        if not is_loopback_target(target):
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


def open_channel(address, max_message_bytes, tls_ca_file=None,
                 tls_cert_file=None, tls_key_file=None, token=None):
    """-> (grpc.Channel, target) for `address` (parse_address), balanced
    where the target names several replicas."""
    target, balanced = parse_address(address)
    options = [("grpc.max_send_message_length", max_message_bytes),
               ("grpc.max_receive_message_length", max_message_bytes)]
    if balanced:
        options.append(("grpc.service_config", BALANCED_SERVICE_CONFIG))
    credentials = _credentials(target, tls_ca_file, tls_cert_file,
                               tls_key_file, token)
    if credentials is None:
        return grpc.insecure_channel(target, options=options), target
    return grpc.secure_channel(target, credentials, options=options), target
