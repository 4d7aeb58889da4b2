"""A client of openpi's websocket policy protocol, written from its
description (issue #31, "The protocol"), not from openpi's code: one
websocket per client, binary msgpack frames with NumPy arrays as
{"__ndarray__": True, "data", "dtype", "shape"} maps (scalars as
{"__npgeneric__": True, "data", "dtype"}), a metadata map on connect, then
one observation map per message answered by one map or by a text frame (an
error, raised as OpenpiServerError). Optional `Authorization: Api-Key <key>`
header; wss with a CA file (and a client certificate for mTLS).

    with WebsocketPolicyClient("127.0.0.1", port, api_key=key) as policy:
        meta = policy.get_server_metadata()
        actions = policy.infer(obs)["actions"]     # float32 [H, n]

AsyncWebsocketPolicyClient is the same on asyncio (one event loop may drive
many); WebsocketPolicyClient runs one on a private loop thread, so it may be
called from any one thread at a time. The raw calls (send_raw, recv_raw)
let tests send frames a well-behaved client would not.
"""

import asyncio
import ssl
import threading

import msgpack
import numpy as np
import websockets

# Keys as openpi's msgpack_numpy writes them: msgpack bin (bytes).
_NDARRAY, _NPGENERIC = b"__ndarray__", b"__npgeneric__"


def _encode(obj):
    """msgpack's default hook: NumPy values as the convention's maps."""
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind in "VOc":
            raise ValueError(f"unsupported dtype: {obj.dtype}")
        return {_NDARRAY: True, b"data": np.ascontiguousarray(obj).tobytes(),
                b"dtype": obj.dtype.str, b"shape": list(obj.shape)}
    if isinstance(obj, np.generic):
        return {_NPGENERIC: True, b"data": obj.item(),
                b"dtype": obj.dtype.str}
    return obj


def _field(obj, name):
    """obj[name] whether the key came as str or as bin."""
    return obj[name] if name in obj else obj[name.encode()]


def _decode(obj):
    """msgpack's object hook: the convention's maps back to NumPy."""
    if obj.get(_NDARRAY) is True or obj.get("__ndarray__") is True:
        return np.ndarray(buffer=_field(obj, "data"),
                          dtype=np.dtype(_field(obj, "dtype")),
                          shape=tuple(_field(obj, "shape")))
    if obj.get(_NPGENERIC) is True or obj.get("__npgeneric__") is True:
        return np.dtype(_field(obj, "dtype")).type(_field(obj, "data"))
    return obj


def packb(obj):
    return msgpack.packb(obj, default=_encode, use_bin_type=True)


def unpackb(data):
    return msgpack.unpackb(data, object_hook=_decode, raw=False)


class OpenpiServerError(RuntimeError):
    """The server answered a text frame ("<CODE>: <message>")."""

    def __init__(self, text):
        super().__init__(text)
        self.text = text
        code, sep, message = text.partition(": ")
        self.code = code if sep else ""
        self.message = message if sep else text


def ssl_context(ca_file, cert_file=None, key_file=None):
    """A client TLS context trusting ca_file (with a client certificate
    when given, for a server that requires one)."""
    context = ssl.create_default_context(cafile=ca_file)
    if cert_file:
        context.load_cert_chain(cert_file, key_file)
    return context


def _headers(api_key, authorization):
    if authorization is not None:  # a test's own header value
        return {"Authorization": authorization}
    return {"Authorization": f"Api-Key {api_key}"} if api_key else {}


class AsyncWebsocketPolicyClient:
    """One websocket policy connection on asyncio: `await connect(...)`,
    then `await infer(obs)`. Not safe for concurrent calls (a call is a
    send and its answer)."""

    def __init__(self, ws, metadata):
        self.ws = ws
        self.metadata = metadata

    @classmethod
    async def connect(cls, host="127.0.0.1", port=8000, api_key=None,
                      ca_file=None, cert_file=None, key_file=None,
                      authorization=None, open_timeout_s=60.0):
        """Opens ws://host:port (wss:// with ca_file) and reads the
        metadata. A refused upgrade raises
        websockets.exceptions.InvalidStatusCode (.status_code)."""
        scheme = "wss" if ca_file else "ws"
        ws = await websockets.connect(
            f"{scheme}://{host}:{port}", compression=None, max_size=None,
            extra_headers=_headers(api_key, authorization),
            ssl=ssl_context(ca_file, cert_file, key_file) if ca_file else None,
            open_timeout=open_timeout_s)
        try:
            first = await ws.recv()
            if isinstance(first, str):
                raise OpenpiServerError(first)
            return cls(ws, unpackb(first))
        except BaseException:
            await ws.close()
            raise

    async def infer_raw(self, frame):
        """Sends one frame (bytes: binary, str: text) -> the answer frame."""
        await self.ws.send(frame)
        return await self.ws.recv()

    async def infer(self, obs):
        """One observation -> the answer map; OpenpiServerError for a text
        frame."""
        reply = await self.infer_raw(packb(obs))
        if isinstance(reply, str):
            raise OpenpiServerError(reply)
        return unpackb(reply)

    async def close(self):
        await self.ws.close()


class WebsocketPolicyClient:
    """The synchronous client (openpi's WebsocketClientPolicy API: infer,
    get_server_metadata), over AsyncWebsocketPolicyClient on a private
    event loop thread that lives as long as the client."""

    def __init__(self, host="127.0.0.1", port=8000, api_key=None,
                 ca_file=None, cert_file=None, key_file=None,
                 authorization=None, timeout_s=120.0):
        """timeout_s: a hang guard on each call, not a deadline the
        protocol knows."""
        self.timeout_s = timeout_s
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._loop.run_forever,
                                        name="openpi-ws", daemon=True)
        self._thread.start()
        try:
            self._client = self._run(AsyncWebsocketPolicyClient.connect(
                host, port, api_key, ca_file, cert_file, key_file,
                authorization, open_timeout_s=timeout_s))
        except BaseException:
            self._stop_loop()
            raise

    def _run(self, coroutine):
        future = asyncio.run_coroutine_threadsafe(coroutine, self._loop)
        return future.result(self.timeout_s)

    def _stop_loop(self):
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(self.timeout_s)
        self._loop.close()

    def get_server_metadata(self):
        return self._client.metadata

    def infer(self, obs):
        return self._run(self._client.infer(obs))

    def infer_raw(self, frame):
        return self._run(self._client.infer_raw(frame))

    def send_raw(self, frame):
        self._run(self._client.ws.send(frame))

    def recv_raw(self):
        """The next frame; websockets.exceptions.ConnectionClosed (.code,
        .reason) once the server has closed."""
        return self._run(self._client.ws.recv())

    def close(self):
        if self._loop.is_closed():
            return
        try:
            self._run(self._client.close())
        finally:
            self._stop_loop()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
