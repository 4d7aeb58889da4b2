"""Episodes: one task, one initial state, one policy, until success or the
step limit.

Per control tick the policy sees the world (the server policy renders the
world's views at the model's image size and the robot state), its action
steps the world, and the task's success predicate ends the episode early.
The world is `kinematic` (scene.Scene, the default) or `mujoco` (contact
physics, worlds.py). Two policies:

- ServerPolicy: gcvla_server through gcvla_client. One Episode per
  episode, named by EpisodeSpec.episode_id, wrapped in an
  ActionChunkBroker (single-arm layout by dim name; executes the first
  actions_per_chunk rows of each chunk, then replans). Views are rendered
  only when the broker actually sends them (on replans).
- ExpertPolicy: the scripted expert on the true state (no server).

A policy object may be shared by many threads (the server policy shares
one PolicyClient, so the server batches the episodes); each episode's
controller belongs to the thread running it.
"""

import collections.abc
import dataclasses
import time
from typing import Dict, List, Optional

import numpy as np

from gcvla_client import ActionChunkBroker, ActionLayout

from .tasks import PROTOCOL_SEED, Task
from .worlds import start_episode, world_views

# Ablation presets: name -> per-request options (gcvla_client option names).
# Reader interventions run with GCRF off, as in the paper's mechanism table.
ABLATIONS = {
    "router": {"gcrf_mode": "router", "placement": "all_steps",
               "reader_mode": "full"},
    "off": {"gcrf_mode": "off", "reader_mode": "full"},
    "forced_on": {"gcrf_mode": "forced_on", "placement": "all_steps",
                  "reader_mode": "full"},
    "terminal_impulse": {"gcrf_mode": "router",
                         "placement": "terminal_impulse",
                         "reader_mode": "full"},
    "first_step_impulse": {"gcrf_mode": "router",
                           "placement": "first_step_impulse",
                           "reader_mode": "full"},
    "reader_removed": {"gcrf_mode": "off", "reader_mode": "removed"},
    "reader_head": {"gcrf_mode": "off", "reader_mode": "head_slots_only"},
    "reader_wrist": {"gcrf_mode": "off", "reader_mode": "wrist_slots_only"},
}
# The per-request mechanism options and their values, as gcvla_client names
# them (client/python/README.md); the client checks them again per request.
ABLATION_OPTION_TABLES = {
    "gcrf_mode": ("router", "off", "forced_on"),
    "placement": ("all_steps", "terminal_impulse", "first_step_impulse"),
    "reader_mode": ("full", "removed", "head_slots_only", "wrist_slots_only"),
}


def parse_ablation(text):
    """"router" (a preset) or "NAME=key:value+key:value" (custom, keys from
    ABLATION_OPTION_TABLES). -> (name, options)."""
    if "=" not in text:
        if text not in ABLATIONS:
            raise ValueError(f"ablation {text!r}: presets are "
                             f"{', '.join(ABLATIONS)}, or NAME=key:value+..."
                             )
        return text, dict(ABLATIONS[text])
    name, _, spec = text.partition("=")
    options = {}
    for item in spec.split("+"):
        key, _, value = item.partition(":")
        table = ABLATION_OPTION_TABLES.get(key)
        if table is None:
            raise ValueError(f"ablation {name!r}: option {key!r}; use "
                             f"{', '.join(ABLATION_OPTION_TABLES)}")
        if value not in table:
            raise ValueError(f"ablation {name!r}: {key}={value!r}; use one "
                             f"of {', '.join(table)}")
        options[key] = value
    if not name:
        raise ValueError(f"ablation {text!r} has no name")
    return name, options


@dataclasses.dataclass(frozen=True)
class EpisodeSpec:
    task: Task
    initial_state: int
    ablation: str = "router"
    options: Dict[str, str] = dataclasses.field(default_factory=dict)
    max_steps: Optional[int] = None  # None: the task family's limit
    seed: int = PROTOCOL_SEED  # the initial-state cohort
    # Appended to the id ("/<tag>"): a Stage-4 collection's base-policy and
    # intervention rollouts of one initial state are separate episodes of
    # the rollout log.
    id_tag: str = ""

    @property
    def episode_id(self):
        """The server derives x_0 seeds from (episode_id, step), so this
        name fixes them. It leaves the ablation out: every ablation of an
        episode sees the same x_0 at the same replan (common random
        numbers), which makes per-episode comparisons paired."""
        return (f"gcvla-sim/{self.seed}/{self.task.task_id}/"
                f"{self.initial_state:03d}" +
                (f"/{self.id_tag}" if self.id_tag else ""))

    @property
    def step_limit(self):
        return self.task.max_steps if self.max_steps is None else \
            self.max_steps


@dataclasses.dataclass
class EpisodeRecord:
    suite: str
    task: str
    family: str
    initial_state: int
    ablation: str
    episode_id: str
    success: bool
    steps: int  # control ticks executed
    replans: int  # server calls (0 for the expert)
    router_interventions: int  # replans with gcrf.intervened
    mu_selected: int  # replans where Q(c, mu) > Q(c, 0) + m kept mu
    wall_s: float
    final_state: str = ""  # sha256 prefix of the last scene's JSON
    replan_latency_ms: List[float] = dataclasses.field(default_factory=list)
    batch_sizes: List[int] = dataclasses.field(default_factory=list)

    def to_json(self):
        d = dataclasses.asdict(self)
        d.pop("replan_latency_ms")
        d.pop("batch_sizes")
        d["wall_s"] = round(self.wall_s, 4)
        return d


def state_vector(scene, state_dim):
    """scene.robot_state() (8 entries, LIBERO's order; a Scene or a world's
    episode) truncated or zero-padded to the model's state_dim."""
    q = np.zeros(state_dim, np.float32)
    raw = scene.robot_state()[:state_dim]
    q[:raw.size] = raw
    return q


class _LazyViews(collections.abc.Mapping):
    """The camera views of one tick, rendered on first access: the broker
    only reads them when it replans."""

    def __init__(self, episode, size, views):
        self._episode, self._size, self._views = episode, size, tuple(views)
        self._cache = {}
        self.rendered = False

    def __getitem__(self, view):
        if view not in self._views:
            raise KeyError(view)
        if view not in self._cache:
            self._cache[view] = self._episode.render_rgb(view, self._size)
            self.rendered = True
        return self._cache[view]

    def __iter__(self):
        return iter(self._views)

    def __len__(self):
        return len(self._views)


def simulator_arm(info):
    """The arm of a model's action layout the simulator drives: None for a
    single-arm package, "left" for a bimanual one (the simulator has one
    arm); ValueError for a layout that is neither."""
    layout = ActionLayout.from_model_info(info)
    if layout.is_single_arm:
        return None
    if layout.is_bimanual:
        return "left"
    raise ValueError(f"model {info.config_name} names action dims "
                     f"{info.dim_names}: neither single-arm nor bimanual")


class ServerPolicy:
    """gcvla_server through one shared PolicyClient."""

    def __init__(self, client, actions_per_chunk=5, image_encoding="rgb8",
                 stream=False, timeout_s=None, report_outcomes=False,
                 world="kinematic"):
        self.client = client
        self.world = world
        self.report_outcomes = report_outcomes
        self.info = client.model_info()
        self.actions_per_chunk = actions_per_chunk
        self.image_encoding = image_encoding
        self.stream = stream
        self.timeout_s = timeout_s
        self.arm = simulator_arm(self.info)
        self.views = [v for v in world_views(world)
                      if v in self.info.camera_slots]
        if not self.views:
            raise ValueError(f"model camera slots {self.info.camera_slots} "
                             f"include none of {world_views(world)}")

    def describe(self):
        i = self.info
        return {"policy": "server", "address": self.client.address,
                "config_name": i.config_name, "fingerprint": i.fingerprint,
                "image_size": i.image_size, "state_dim": i.state_dim,
                "action_horizon": i.action_horizon,
                "dim_names": list(i.dim_names),
                "camera_slots": list(i.camera_slots),
                "views_sent": list(self.views), "arm": self.arm or "single"}

    def run(self, spec):
        sim = start_episode(self.world, spec.task, spec.initial_state,
                              spec.seed)
        options = dict(spec.options)
        if self.timeout_s is not None:
            options["timeout"] = self.timeout_s
        episode = self.client.episode(
            spec.episode_id, stream=self.stream,
            instruction=spec.task.instruction,
            image_encoding=self.image_encoding, diagnostics="summary",
            **options)
        broker = ActionChunkBroker(episode, self.actions_per_chunk,
                                   layout="single_arm", arm=self.arm)
        record = _new_record(spec)
        start = time.monotonic()
        try:
            for _ in range(spec.step_limit):
                views = _LazyViews(sim, self.info.image_size, self.views)
                before = broker.replans
                action = broker.act(views, state_vector(sim,
                                                        self.info.state_dim))
                if broker.replans != before:
                    _count_replan(record, broker.last_result)
                sim.step(action)
                record.steps += 1
                if sim.success():
                    record.success = True
                    break
            if self.report_outcomes:  # Stage 4: label the rollout log
                episode.report_outcome(record.success)
        finally:
            episode.close()
        record.replans = broker.replans
        return _finish(record, sim, start)


class ExpertPolicy:
    """The scripted expert (the world's true state; no server, no
    rendering)."""

    def __init__(self, world="kinematic"):
        self.world = world

    def describe(self):
        return {"policy": "expert"}  # the world is in the protocol

    def run(self, spec):
        sim = start_episode(self.world, spec.task, spec.initial_state,
                              spec.seed)
        record = _new_record(spec)
        start = time.monotonic()
        for _ in range(spec.step_limit):
            sim.step(sim.expert_action())
            record.steps += 1
            if sim.success():
                record.success = True
                break
        return _finish(record, sim, start)


def _new_record(spec):
    t = spec.task
    return EpisodeRecord(suite=t.suite, task=t.name, family=t.family,
                         initial_state=spec.initial_state,
                         ablation=spec.ablation, episode_id=spec.episode_id,
                         success=False, steps=0, replans=0,
                         router_interventions=0, mu_selected=0, wall_s=0.0)


def _finish(record, episode, start):
    record.wall_s = time.monotonic() - start
    record.final_state = episode.final_state()
    return record


def _count_replan(record, result):
    record.replan_latency_ms.append(result.latency_s * 1e3)
    record.batch_sizes.append(result.timing.batch_size)
    if result.gcrf is not None:
        record.router_interventions += int(result.gcrf.intervened)
        record.mu_selected += int(result.gcrf.mu_selected)
