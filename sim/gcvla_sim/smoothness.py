"""How smoothly an episode's executed actions join: the real-time chunking
evaluation's measures (rtc_eval.py).

Actions are per-tick transitions [dx dy dz drx dry drz gripper] (a
velocity command), so a jump between consecutive actions is a jump in
velocity, and the second difference of the actions is jerk (per tick³).
Both are taken over the translation dims dx, dy, dz, in metres per tick,
as commanded (before the world's clip to scene.MAX_STEP_M): the kinematic
world ignores drx and dry, drz is in radians (another unit), and the
gripper is a command whose changes are meant to be steps.

- step change at tick t (t >= 1): max over dx, dy, dz |a_t - a_{t-1}|.
- discontinuity: the largest step change at switch ticks (where a_t comes
  from another chunk than a_{t-1}) against the largest at the other ticks;
  and the mean step change at each (the maxima are over unequal numbers of
  ticks: an episode has about four other ticks per switch).
- mean jerk: the mean over t >= 2 of the Euclidean norm of
  a_t - 2 a_{t-1} + a_{t-2}.
"""

import numpy as np

MOTION_DIMS = 3  # dx, dy, dz


def _motion(actions):
    a = np.asarray(actions, dtype=np.float64)
    if a.ndim != 2:
        raise ValueError(f"actions: expected ticks x dims, got shape "
                         f"{a.shape}")
    return a[:, :MOTION_DIMS]


def step_changes(actions):
    """-> (T - 1,): entry t - 1 is tick t's max |a_t - a_{t-1}|."""
    a = _motion(actions)
    if len(a) < 2:
        return np.zeros(0)
    return np.abs(np.diff(a, axis=0)).max(axis=1)


def _split(actions, switch_ticks):
    """-> (step changes at switch ticks, at the other ticks >= 1)."""
    changes = step_changes(actions)
    at_switch = np.zeros(len(changes), bool)
    for t in switch_ticks:
        if 1 <= t <= len(changes):
            at_switch[t - 1] = True
    return changes[at_switch], changes[~at_switch]


def discontinuity(actions, switch_ticks, reduce=np.max):
    """-> (largest step change at switch ticks, largest at the others), or
    with reduce=np.mean the means; None for a side with no tick (tick 0 has
    no predecessor and counts as neither)."""
    switch, other = _split(actions, switch_ticks)
    return (float(reduce(switch)) if len(switch) else None,
            float(reduce(other)) if len(other) else None)


def mean_jerk(actions):
    """The mean over t >= 2 of |a_t - 2 a_{t-1} + a_{t-2}|_2; 0 with fewer
    than three ticks."""
    a = _motion(actions)
    if len(a) < 3:
        return 0.0
    second = a[2:] - 2.0 * a[1:-1] + a[:-2]
    return float(np.linalg.norm(second, axis=1).mean())
