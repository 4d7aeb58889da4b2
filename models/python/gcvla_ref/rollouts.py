"""Reads the server's rollout log (`gcvla_server --rollout_log_dir DIR`)
into numpy arrays for Stage 4 (GCRF) training. numpy only: no grpc, no
torch (importing gcvla_ref.rollouts loads neither).

    from gcvla_ref.rollouts import load_rollouts
    r = load_rollouts("/var/log/gcvla/rollouts")
    r.context.shape, r.latent.shape, r.success.mean(), r.unlabeled_steps

The format (shard names, the step and outcome records, their fields and
how floats and strings are written) is tests/golden/rollout_log.json, which
the server's writer (server/rollout_log.cc) and this reader are both tested
against.

How it is read: shards in (timestamp, pid, seq) order. A file's last line
without '\n', or one that is not valid JSON (a writer that crashed), is
skipped and counted; any other malformed line (bad JSON, a missing field,
a wrong type or width, a non-finite float, an unknown "kind") is an error
naming the file, line and field. Every record names the tenant that
produced it (the caller's token's tenant, server/auth_tokens.h): an
episode is (tenant, episode_id), so one tenant's records never replace,
label or mix with another's, even under the same episode id. Steps are
de-duplicated on (tenant, episode_id, step) and outcomes per (tenant,
episode_id), the last by (time_unix_us, then file order) winning. An
episode's steps take its own tenant's outcome; steps of episodes without
one are counted, not returned. All step records must come from one package
fingerprint.
"""

import dataclasses
import json
import os
import re
from typing import List, Optional, Set

import numpy as np

SHARD_PATTERN = re.compile(
    r"^rollouts-(\d{8}T\d{6}Z)-(\d+)-(\d{6})\.jsonl$")
GCRF_MODES = ("router", "off", "forced_on")

# field -> kind of value; vectors are checked for length separately.
_STEP_FIELDS = {
    "tenant": "str", "episode_id": "str", "step": "int", "fingerprint": "str",
    "gcrf_mode": "mode", "sigma": "float", "context": "vector",
    "mu": "vector", "latent": "vector", "intervened": "bool",
    "router_decision": "bool", "router_probability": "float",
    "q_mu": "float", "q_zero": "float", "mu_selected": "bool",
    "time_unix_us": "int",
}
_OUTCOME_FIELDS = {"tenant": "str", "episode_id": "str", "success": "bool",
                   "time_unix_us": "int"}


@dataclasses.dataclass
class Rollouts:
    """The labeled steps, one row each, sorted by (tenant, episode_id,
    step)."""
    context: np.ndarray             # (N, C) float32: c_t
    mu: np.ndarray                  # (N, L) float32: mu_theta(c_t)
    latent: np.ndarray              # (N, L) float32: z used when b_t = 1
    intervened: np.ndarray          # (N,) bool: b_t applied
    router_decision: np.ndarray     # (N,) bool
    router_probability: np.ndarray  # (N,) float32
    q_mu: np.ndarray                # (N,) float32: Q(c, mu)
    q_zero: np.ndarray              # (N,) float32: Q(c, 0)
    mu_selected: np.ndarray         # (N,) bool
    sigma: np.ndarray               # (N,) float32: 0 = no sampling
    step: np.ndarray                # (N,) int64
    success: np.ndarray             # (N,) bool: the episode's outcome
    time_unix_us: np.ndarray        # (N,) int64
    episode_id: List[str]
    tenant: List[str]               # who ran the step (and labeled it)
    gcrf_mode: List[str]
    fingerprints: Set[str]          # of every step record read
    unlabeled_steps: int = 0        # steps of episodes with no outcome
    unlabeled_episodes: int = 0
    skipped_lines: int = 0          # crashed writers' last lines
    duplicate_steps: int = 0        # step records dropped by the dedup
    outcomes_without_steps: int = 0
    episodes: int = 0               # labeled (tenant, episode_id) pairs
                                    # with >= 1 step
    successful_episodes: int = 0
    files: List[str] = dataclasses.field(default_factory=list)

    def __len__(self):
        return len(self.episode_id)

    @property
    def fingerprint(self):
        """The one package fingerprint of the log (None if it is empty)."""
        return next(iter(self.fingerprints), None)


def list_shards(directory):
    """Shard paths in (timestamp, pid, seq) order; ValueError if none."""
    try:
        names = os.listdir(directory)
    except OSError as e:
        raise ValueError(f"rollout log directory {directory}: cannot list "
                         f"it: {e.strerror}") from None
    keyed = []
    for name in names:
        m = SHARD_PATTERN.match(name)
        if m and os.path.isfile(os.path.join(directory, name)):
            keyed.append(((m.group(1), int(m.group(2)), int(m.group(3))),
                          name))
    if not keyed:
        raise ValueError(f"rollout log directory {directory} has no shard "
                         "(rollouts-<UTC time>-<pid>-<seq>.jsonl)")
    return [os.path.join(directory, name) for _, name in sorted(keyed)]


def _finite_float32(value):
    try:
        with np.errstate(over="ignore"):
            return bool(np.isfinite(np.float32(value)))
    except OverflowError:  # an integer beyond any float
        return False


def _check_value(where, field, kind, value, width):
    if kind == "str":
        ok = isinstance(value, str)
    elif kind == "mode":
        ok = value in GCRF_MODES
    elif kind == "bool":
        ok = isinstance(value, bool)
    elif kind == "int":
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif kind == "float":
        ok = (isinstance(value, (int, float)) and
              not isinstance(value, bool) and _finite_float32(value))
    else:  # vector: checked and converted to float32 in one go
        if not isinstance(value, list):
            raise ValueError(f"{where}: field '{field}' must be an array of "
                             f"{width} numbers")
        if len(value) != width:
            raise ValueError(f"{where}: field '{field}' has {len(value)} "
                             f"values, expected {width}")
        array = np.asarray(value)
        ok = array.ndim == 1 and array.dtype.kind in "iuf"
        if ok:
            with np.errstate(over="ignore"):
                array = array.astype(np.float32)
            ok = bool(np.isfinite(array).all())
        if ok:
            return array
    if not ok:
        expected = {"str": "a string", "bool": "true or false",
                    "int": "an integer", "float": "a finite number",
                    "mode": " or ".join(f'"{m}"' for m in GCRF_MODES),
                    "vector": "finite 32-bit floats"}[kind]
        raise ValueError(f"{where}: field '{field}' must be {expected}, got "
                         f"{json.dumps(value)[:80]}")
    return value


# vector field -> the width it is held to ("mu" and "latent" share L).
_WIDTH_KEY = {"context": "context", "mu": "latent", "latent": "latent"}


def _check_record(where, record, widths):
    """Checks the fields and converts vectors to float32 arrays in place.
    widths: "context"/"latent" -> expected length (None: learn it)."""
    kind = record.get("kind")
    if kind == "step":
        fields = _STEP_FIELDS
    elif kind == "outcome":
        fields = _OUTCOME_FIELDS
    else:
        raise ValueError(f"{where}: unknown record kind "
                         f"{json.dumps(kind)[:80]} (expected \"step\" or "
                         "\"outcome\")")
    for field, field_kind in fields.items():
        if field not in record:
            raise ValueError(f"{where}: {kind} record has no field "
                             f"'{field}'")
        width = None
        if field_kind == "vector":
            key = _WIDTH_KEY[field]
            if widths[key] is None and isinstance(record[field], list):
                widths[key] = len(record[field])
            width = widths[key]
        record[field] = _check_value(where, field, field_kind,
                                     record[field], width)
    return kind


def _read_shard(path, widths, on_record):
    """Calls on_record(kind, record, line number) per record; returns the
    number of skipped lines (0 or 1: the last one, from a crashed
    writer)."""
    with open(path, "rb") as f:
        data = f.read()
    lines = data.split(b"\n")
    # data ends with '\n' -> the last piece is empty; otherwise it is an
    # unterminated last line.
    terminated = lines[-1] == b""
    if terminated:
        lines.pop()
    skipped = 0
    for number, raw in enumerate(lines, 1):
        last = number == len(lines)
        if last and not terminated:
            skipped += 1
            continue
        where = f"{path}:{number}"
        try:
            record = json.loads(raw.decode("utf-8"))
        except ValueError:  # UnicodeDecodeError is a ValueError too
            if last:
                skipped += 1
                continue
            raise ValueError(f"{where}: not a valid JSON line") from None
        if not isinstance(record, dict):
            raise ValueError(f"{where}: not a JSON object")
        kind = _check_record(where, record, widths)
        on_record(kind, record, number)
    return skipped


def load_rollouts(directory, context_dim: Optional[int] = None,
                  latent_dim: Optional[int] = None):
    """Reads every shard of `directory` -> Rollouts over the labeled steps.

    context_dim / latent_dim: the expected widths of "context" and of
    "mu"/"latent" (3 * gcrf.context_part_dim and action.horizon *
    action.dim of the package); None takes them from the first step record
    and holds every other record to it. ValueError (naming the file, line
    and field) for a malformed record, a directory without shards, or a log
    that mixes package fingerprints."""
    widths = {"context": context_dim, "latent": latent_dim}
    steps = {}     # (tenant, episode_id, step) -> (order, record)
    outcomes = {}  # (tenant, episode_id) -> (order, success)
    counts = dict(duplicate_steps=0)
    fingerprints = {}  # fingerprint -> first "file:line" it appeared at
    shards = list_shards(directory)

    skipped = 0
    for file_index, path in enumerate(shards):
        def on_record(kind, record, number, path=path,
                      file_index=file_index):
            order = (record["time_unix_us"], file_index, number)
            episode = (record["tenant"], record["episode_id"])
            if kind == "outcome":
                old = outcomes.get(episode)
                if old is None or old[0] < order:
                    outcomes[episode] = (order, record["success"])
                return
            fingerprints.setdefault(record["fingerprint"],
                                    f"{path}:{number}")
            key = episode + (record["step"],)
            old = steps.get(key)
            if old is not None:
                counts["duplicate_steps"] += 1
                if old[0] > order:
                    return
            steps[key] = (order, record)
        skipped += _read_shard(path, widths, on_record)

    if len(fingerprints) > 1:
        listed = ", ".join(f"{fp} (first at {where})"
                           for fp, where in sorted(fingerprints.items()))
        raise ValueError(f"rollout log {directory} mixes model packages: "
                         f"{listed}; train on one package's log at a time")

    labeled = sorted(k for k in steps if k[:2] in outcomes)
    records = [steps[k][1] for k in labeled]
    episodes = sorted({k[:2] for k in labeled})
    stepped = {k[:2] for k in steps}

    def column(field, dtype):
        return np.array([r[field] for r in records], dtype=dtype)

    def matrix(field):
        width = widths[_WIDTH_KEY[field]] or 0
        if not records:
            return np.zeros((0, width), np.float32)
        return np.stack([r[field] for r in records])

    return Rollouts(
        context=matrix("context"), mu=matrix("mu"), latent=matrix("latent"),
        intervened=column("intervened", bool),
        router_decision=column("router_decision", bool),
        router_probability=column("router_probability", np.float32),
        q_mu=column("q_mu", np.float32), q_zero=column("q_zero", np.float32),
        mu_selected=column("mu_selected", bool),
        sigma=column("sigma", np.float32),
        step=column("step", np.int64),
        success=np.array([outcomes[k[:2]][1] for k in labeled], dtype=bool),
        time_unix_us=column("time_unix_us", np.int64),
        episode_id=[k[1] for k in labeled],
        tenant=[k[0] for k in labeled],
        gcrf_mode=[r["gcrf_mode"] for r in records],
        fingerprints=set(fingerprints),
        unlabeled_steps=len(steps) - len(labeled),
        unlabeled_episodes=len(stepped - set(outcomes)),
        skipped_lines=skipped,
        duplicate_steps=counts["duplicate_steps"],
        outcomes_without_steps=len(set(outcomes) - stepped),
        episodes=len(episodes),
        successful_episodes=sum(1 for e in episodes if outcomes[e][1]),
        files=shards)
