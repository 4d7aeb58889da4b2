"""RealTimeChunkExecutor: one action per control tick while the next chunk
is computed, and chunks joined by real-time chunking (RTC).

ActionChunkBroker stops the robot at every replan. This executor keeps
executing the current chunk while the next request is in flight (Black,
Galliker, Levine 2025, Algorithm 1, in our names):

- The current chunk is indexed by `next_index`, the actions of it executed
  so far. Once next_index >= min_executed_steps and no request is in
  flight, a request starts: it snapshots the observation and
  s = next_index, and takes d from the DelayTracker (the largest of the
  recent measured delays), clamped to min(s, H - s) (never more than is
  left to execute, and the server's d <= s).
- With rtc_mode guided / guided_hard / prefix the request carries
  RtcOptions(s, d): the server makes the new chunk's first d actions agree
  with the previous chunk's s .. s + d - 1, which the robot executes
  meanwhile. With "off" it does not (naive asynchronous execution).
- On arrival, k actions of the old chunk have been executed since the
  snapshot; the new chunk takes over at index k (its action k is the one
  aligned with the old chunk's s + k). merge="blend" instead averages the
  overlap, LeRobot's async-inference `weighted_average`
  (blend_new_weight * new + (1 - blend_new_weight) * old).
- The old chunk running out before the answer arrives is a stall: the
  tick waits for the answer (counted in `stalls`).

Two ways to run it:

- Real time (delay_steps=None): requests run on one worker thread; a tick
  never waits on the server except at an episode's first step and at a
  stall. run(observe, execute, ticks) is the control loop at period_s on
  the injected clock; or call act() from your own fixed-rate loop.
- Deterministic (delay_steps=d, for simulators): the request is answered
  in the calling thread (the world is paused while the server computes)
  and the answer takes over exactly d ticks later, so a run does not
  depend on the machine's load.

Requests go through the Episode, so stream or unary calls, retries and
failover are today's. A failed request raises its GcvlaError from the
tick that finds it arrived (deterministic: the tick that sends it); the
episode state does not advance, so the next tick starts a new request.

d is only as good as the tracker's estimate: before its first counted
measurement it is `initial_steps` (default 0), so give DelayTracker
(initial_steps=...) your expected delay where the first chunks matter.

Threading: act(), run() and reset() belong to one control thread; the
Episode is used by the worker thread while a request is in flight and by
the control thread otherwise (never by both at once).
"""

import collections
import concurrent.futures
import dataclasses
import math
import time

import numpy as np

from .layout import ChunkRows
from .types import RTC_MODES, RtcOptions

MERGES = ("switch", "blend")


class MonotonicClock:
    """time.monotonic(); the executor's only source of time, and the owner
    of its every wait (a test's fake clock decides when they end)."""

    def now(self):
        return time.monotonic()

    def sleep_until(self, t):
        delay = t - time.monotonic()
        if delay > 0:
            time.sleep(delay)

    def wait_for(self, future):
        """Blocks until `future` is done (a stall)."""
        concurrent.futures.wait([future])


class DelayTracker:
    """The delay estimate d in control steps: the largest of the last
    `window` measured delays, the first `warmup_requests` measurements
    left out (a first call pays for connections and caches);
    `initial_steps` until one counts. Control thread only."""

    def __init__(self, window=8, warmup_requests=1, initial_steps=0):
        if window < 1 or warmup_requests < 0 or initial_steps < 0:
            raise ValueError(f"window={window} must be >= 1, warmup_requests"
                             f"={warmup_requests} and initial_steps="
                             f"{initial_steps} >= 0")
        self.initial_steps = initial_steps
        self.warmup_requests = warmup_requests
        self._recent = collections.deque(maxlen=window)
        self.measured = 0  # measurements seen, warm-up included

    def record(self, steps):
        self.measured += 1
        if self.measured > self.warmup_requests:
            self._recent.append(int(steps))

    def estimate(self, limit):
        """d for the next request, at most `limit` (what is left to
        execute of the current chunk, and s)."""
        d = max(self._recent) if self._recent else self.initial_steps
        return max(0, min(d, limit))


@dataclasses.dataclass
class Tick:
    """Where the action of one tick came from."""
    chunk: int  # replan counter of its chunk (1 = the episode's first)
    index: int  # its row in that chunk
    switched: bool  # from another chunk than the previous tick's action
    stalled: bool = False  # the tick waited for the answer


class _InFlight:
    """One request: its snapshot's s and d, the answer (a Future in real
    time, a result in deterministic mode) and the actions executed since
    the snapshot."""

    def __init__(self, s, d, answer):
        self.s, self.d, self.answer = s, d, answer
        self.executed_since = 0


class RealTimeChunkExecutor:
    """Wraps an Episode (see the module docstring). Not thread-safe: one
    control thread."""

    def __init__(self, episode, min_executed_steps=5, rtc_mode="guided",
                 max_guidance_weight=0.0, delay_steps=None, tracker=None,
                 period_s=None, merge="switch", blend_new_weight=0.7,
                 layout="physical", arm=None, clock=None):
        """min_executed_steps: actions of a chunk executed before the next
        request starts (the paper's s_min; the execution horizon s).
        rtc_mode: off, guided, guided_hard or prefix (RTC_MODES);
        max_guidance_weight: beta, 0 = the package's default.
        delay_steps: None for real time (d from `tracker`), or d for the
        deterministic mode. period_s: the control period run() keeps.
        merge: "switch" or "blend" (blend_new_weight on the new chunk).
        layout, arm: as ActionChunkBroker's."""
        if min_executed_steps < 1:
            raise ValueError(f"min_executed_steps={min_executed_steps} must "
                             "be >= 1")
        if rtc_mode not in RTC_MODES:
            raise ValueError(f"rtc_mode={rtc_mode!r}; use one of "
                             f"{sorted(RTC_MODES)}")
        RtcOptions(rtc_mode, 0, 0, max_guidance_weight)  # checks beta
        if delay_steps is not None and delay_steps < 0:
            raise ValueError(f"delay_steps={delay_steps} must be >= 0")
        if merge not in MERGES:
            raise ValueError(f"merge={merge!r}; use one of {MERGES}")
        if not 0.0 <= blend_new_weight <= 1.0:
            raise ValueError(f"blend_new_weight={blend_new_weight} must be "
                             "in [0, 1]")
        if period_s is not None and not period_s > 0:
            raise ValueError(f"period_s={period_s} must be > 0")
        self._rows = ChunkRows(layout, arm)
        self.episode = episode
        self.min_executed_steps = min_executed_steps
        self.rtc_mode = rtc_mode
        self.max_guidance_weight = max_guidance_weight
        self.delay_steps = delay_steps
        self.tracker = tracker or DelayTracker()
        self.period_s = period_s
        self.merge = merge
        self.blend_new_weight = blend_new_weight
        self.clock = clock or MonotonicClock()
        self._worker = None
        self._reset_counters()

    @property
    def deterministic(self):
        return self.delay_steps is not None

    @property
    def in_flight(self):
        """The real-time request in flight as a concurrent Future (None
        when none is, or in deterministic mode): a test or a monitor can
        wait on it."""
        if self._pending is None or self.deterministic:
            return None
        return self._pending.answer

    def _reset_counters(self):
        self._chunk = None  # rows being executed
        self._next = 0  # next_index: rows of it executed
        self._pending = None
        self._chunk_id = 0
        self.replans = 0
        self.stalls = 0
        self.overruns = 0  # run(): ticks that ended past their slot
        self.last_result = None
        self.last_tick = None
        self.delays_used = []  # d sent with each request after the first
        self.delays_measured = []  # actions executed while each was out

    # ---- one tick ------------------------------------------------------

    def act(self, images, state, instruction=None, **options):
        """The action of this tick. images/state: the observation now
        (copied when a request starts from it); options: per-request
        options as Episode.act takes them (not `rtc`: the executor sets
        it)."""
        if "rtc" in options:
            raise TypeError("rtc is the executor's; set rtc_mode and "
                            "max_guidance_weight on it")
        switched, stalled = False, False
        if self._chunk is None:  # the episode's first step: nothing to run
            self._install(self.episode.act(images, state, instruction,
                                           **options), None, 0)
        else:
            switched = self._take_arrival()
            if self._pending is None and \
                    self._next >= self.min_executed_steps:
                self._start_request(images, state, instruction, options)
                if self.deterministic:  # d = 0: the answer is due now
                    switched = self._take_arrival() or switched
                # (In real time an answer is first looked for at the next
                # tick, so where it takes over does not race the worker.)
            if self._next >= len(self._chunk):
                switched, stalled = self._wait_for_answer(), True
        action = self._chunk[self._next]
        self.last_tick = Tick(self._chunk_id, self._next, switched, stalled)
        self._next += 1
        if self._pending is not None:
            self._pending.executed_since += 1
        return action

    def _start_request(self, images, state, instruction, options):
        s = self._next
        limit = min(s, len(self._chunk) - s)
        d = (self.tracker.estimate(limit) if self.delay_steps is None
             else min(self.delay_steps, limit))
        rtc = None
        if self.rtc_mode != "off":
            rtc = RtcOptions(self.rtc_mode, s, d, self.max_guidance_weight)
        # The snapshot: a lazily rendered view is rendered now, not when
        # the worker reads it after the world has moved on.
        images = {v: np.array(img) for v, img in images.items()}
        state = np.array(state, dtype=np.float32)
        self.delays_used.append(d)
        if self.deterministic:
            answer = self.episode.act(images, state, instruction, rtc=rtc,
                                      **options)
        else:
            if self._worker is None:
                self._worker = concurrent.futures.ThreadPoolExecutor(
                    max_workers=1, thread_name_prefix="gcvla-rtc")
            answer = self._worker.submit(self.episode.act, images, state,
                                         instruction, rtc=rtc, **options)
        self._pending = _InFlight(s, d, answer)

    def _arrived(self):
        p = self._pending
        if self.deterministic:
            return p.executed_since >= p.d
        return p.answer.done()

    def _take_arrival(self, stalled_steps=0):
        """Switches to the answer in flight if it has arrived. The delay
        measured is the actions executed since the snapshot, plus the
        ticks a stall stood still."""
        if self._pending is None or not self._arrived():
            return False
        p, self._pending = self._pending, None
        result = p.answer if self.deterministic else p.answer.result()
        measured = p.executed_since + stalled_steps
        if not self.deterministic:
            self.tracker.record(measured)
        self.delays_measured.append(measured)
        self._install(result, p, p.executed_since)
        return True

    def _wait_for_answer(self):
        """A stall: the chunk is used up before its successor arrived (a
        real-time round trip longer than what was left to execute)."""
        self.stalls += 1
        start = self.clock.now()
        self.clock.wait_for(self._pending.answer)
        waited_s = self.clock.now() - start
        stalled_steps = (1 if self.period_s is None else
                         max(1, math.ceil(waited_s / self.period_s)))
        return self._take_arrival(stalled_steps)

    def _install(self, result, request, k):
        """The answer's rows take over at index k; with merge="blend" the
        rows that overlap what was left of the old chunk are averaged."""
        rows = np.asarray(self._rows(result), dtype=np.float32)
        if request is not None and self.merge == "blend":
            rows = blend_overlap(self._chunk, rows, request.s, k,
                                 self.blend_new_weight)
        if self._chunk is None and self.min_executed_steps > len(rows):
            raise ValueError(f"min_executed_steps={self.min_executed_steps}"
                             f" is more than the action horizon "
                             f"{len(rows)}")
        self._chunk, self._next = rows, k
        self.replans += 1
        self._chunk_id = self.replans
        self.last_result = result

    # ---- the control loop ----------------------------------------------

    def run(self, observe, execute, ticks, instruction=None, **options):
        """The control loop: every period_s on the clock, observe() ->
        (images, state), one act(), execute(action). Stops after `ticks`
        ticks or when execute returns True. A tick that ends past its slot
        (a stall, a slow observe or execute) is an overrun: the next one
        starts at once and the schedule restarts from it, without
        catch-up ticks. -> ticks run."""
        if self.period_s is None:
            raise ValueError("run() needs period_s")
        slot = self.clock.now()
        for done in range(1, ticks + 1):
            self.clock.sleep_until(slot)
            images, state = observe()
            if execute(self.act(images, state, instruction, **options)):
                return done
            slot += self.period_s
            now = self.clock.now()
            if now > slot:
                self.overruns += 1
                slot = now
        return ticks

    def reset(self, episode_id=None):
        """A new episode; waits for a request in flight to finish first
        (the Episode is the worker's until then). The tracker is kept: it
        measures the link, not the episode."""
        if self._pending is not None and not self.deterministic:
            self.clock.wait_for(self._pending.answer)
        self.episode.reset(episode_id)
        self._reset_counters()

    def close(self):
        if self._pending is not None and not self.deterministic:
            self.clock.wait_for(self._pending.answer)
        self._pending = None
        if self._worker is not None:
            self._worker.shutdown(wait=True)
            self._worker = None


def blend_overlap(old, new, s, k, new_weight):
    """The new chunk's rows with those that overlap the old chunk's rest
    averaged: row i of `new` (k <= i < H - s) is aligned with row s + i of
    `old`, and becomes new_weight * new[i] + (1 - new_weight) *
    old[s + i]. Rows before k are never executed; rows from H - s on have
    no old counterpart and stay."""
    out = np.array(new, dtype=np.float32, copy=True)
    end = min(len(new), len(old) - s)
    if end > k:
        out[k:end] = (new_weight * out[k:end] +
                      (1.0 - new_weight) * np.asarray(old)[s + k:s + end])
    return out
