"""Fakes of what the client's code reads from gRPC."""


class FakeRpcError:
    """What gcvla_client.errors' retry rules read of a grpc.RpcError."""

    def __init__(self, code, details):
        self._code, self._details = code, details

    def code(self):
        return self._code

    def details(self):
        return self._details


class FakeClock:
    """A clock the test owns (gcvla_client.realtime's interface): now()
    moves only when sleep_until() or wait_for() moves it. wait_for(future)
    runs `on_wait` first (e.g. lets a FakeEpisode answer), waits for the
    future, then advances by `wait_s`."""

    def __init__(self, start_s=0.0, wait_s=0.0):
        self.t = start_s
        self.wait_s = wait_s
        self.on_wait = None
        self.sleeps = []  # every sleep_until target

    def now(self):
        return self.t

    def sleep_until(self, t):
        self.sleeps.append(t)
        self.t = max(self.t, t)

    def wait_for(self, future):
        if self.on_wait is not None:
            self.on_wait()
        future.result(timeout=30)
        self.t += self.wait_s


class FakeResult:
    """What an executor reads of an ActResult: `actions` (H x dims), the
    transport rows and their layout (the single-arm names for 7 dims), and
    RtcDiagnostics as the server gives them when RTC was off."""

    def __init__(self, step, actions):
        from gcvla_client import ARM_DIMS, RtcDiagnostics
        self.step = step
        self.actions = actions
        self.raw_actions = actions
        dims = actions.shape[1]
        self.physical_dims = list(range(dims))
        self.dim_names = (list(ARM_DIMS) if dims == len(ARM_DIMS) else
                          [f"a{i}" for i in range(dims)])
        self.rtc = RtcDiagnostics()


class FakeEpisode:
    """An Episode answering chunk c (1 for the first call) with rows
    actions[i] = [c * 100 + i] * dims, so an action names its chunk and
    row; or, given `chunks`, the rows of chunks[c - 1]. Records each call's
    (state, rtc option, other options). With gated=True every act() blocks
    until the test calls answer() (once per call), so the test decides
    when a request in flight returns. act() may run on another thread."""

    def __init__(self, horizon=10, dims=7, chunks=None, gated=False):
        import threading
        self.horizon, self.dims, self.chunks = horizon, dims, chunks
        self.calls = []
        self.resets = 0
        self._gate = threading.Semaphore(0) if gated else None

    def answer(self, n=1):
        for _ in range(n):
            self._gate.release()

    def act(self, images, state, instruction=None, rtc=None, **options):
        import numpy as np
        self.calls.append({"state": np.array(state), "rtc": rtc,
                           "options": dict(options),
                           "images": dict(images)})
        if self._gate is not None:
            self._gate.acquire()
        c = len(self.calls)
        if self.chunks is not None:
            rows = np.asarray(self.chunks[c - 1], dtype=np.float32)
        else:
            rows = (c * 100 + np.arange(self.horizon, dtype=np.float32))[
                :, None].repeat(self.dims, axis=1)
        return FakeResult(c - 1, rows)

    def reset(self, episode_id=None):
        self.resets += 1
        self.calls = []

    def close(self):
        pass
