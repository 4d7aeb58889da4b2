"""Random observations for the tests: RGB8 views and a robot state, from a
seed."""

import numpy as np

VIEWS = ("head", "wrist_left", "wrist_right")


def observation(seed, size=32, views=VIEWS, state_scale=2.0):
    rng = np.random.default_rng(seed)
    images = {v: rng.integers(0, 256, (size, size, 3), dtype=np.uint8)
              for v in VIEWS}
    state = (rng.normal(size=8) * state_scale).astype(np.float32)
    return {v: images[v] for v in views}, state
