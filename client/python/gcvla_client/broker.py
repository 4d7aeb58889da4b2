"""ActionChunkBroker: one action per control tick from chunked replans.

As openpi's ActionChunkBroker: it asks the policy for a chunk, hands out its
first `actions_per_chunk` rows one per call, then replans from the newest
observation. With actions_per_chunk = H_A it executes whole chunks;
smaller values replan more often (closed loop) at more server calls.
"""

import numpy as np

from .layout import ChunkRows


class ActionChunkBroker:
    """Wraps an Episode. Not thread-safe (one control loop)."""

    def __init__(self, episode, actions_per_chunk, layout="physical",
                 arm=None):
        """layout: "physical" (result.actions columns), "raw" (the 32-wide
        row), "single_arm" (7) or "bimanual" (14), mapped by dim names."""
        if actions_per_chunk < 1:
            raise ValueError(f"actions_per_chunk={actions_per_chunk} must be "
                             ">= 1")
        self.episode = episode
        self.actions_per_chunk = actions_per_chunk
        self._rows = ChunkRows(layout, arm)
        self._chunk = None
        self._next = 0
        self.replans = 0
        self.last_result = None

    def act(self, images, state, instruction=None, **options):
        """The next action; replans (one server call) when the current
        chunk's first actions_per_chunk rows are used up."""
        if self._chunk is None or self._next >= min(self.actions_per_chunk,
                                                    len(self._chunk)):
            result = self.episode.act(images, state, instruction, **options)
            self.last_result = result
            self._chunk = np.asarray(self._rows(result))
            self._next = 0
            self.replans += 1
        action = self._chunk[self._next]
        self._next += 1
        return action

    def reset(self, episode_id=None):
        self.episode.reset(episode_id)
        self._chunk = None
        self._next = 0
