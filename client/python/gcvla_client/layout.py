"""ActionLayout: from the 32-wide transport row to a robot's action vector.

The server's rows are action_dim wide; ModelInfo.physical_dims says which
columns are real and dim_names names them. A single-arm package names
[dx, dy, dz, drx, dry, drz, gripper]; a bimanual one the same with "left."
and "right." prefixes. The adapter looks columns up by name, so it does not
depend on where a package puts them in the row.
"""

import numpy as np

ARM_DIMS = ("dx", "dy", "dz", "drx", "dry", "drz", "gripper")


class ActionLayout:
    """Built once from ModelInfo (or its physical_dims and dim_names);
    immutable, thread-safe."""

    def __init__(self, physical_dims, dim_names, action_dim=32):
        if len(physical_dims) != len(dim_names):
            raise ValueError("physical_dims and dim_names differ in length")
        self.action_dim = action_dim
        self.column = dict(zip(dim_names, physical_dims))

    @classmethod
    def from_model_info(cls, info):
        return cls(info.physical_dims, info.dim_names, info.action_dim)

    @property
    def is_bimanual(self):
        return all(f"{side}.{d}" in self.column for side in ("left", "right")
                   for d in ARM_DIMS)

    @property
    def is_single_arm(self):
        return all(d in self.column for d in ARM_DIMS)

    def _columns(self, names):
        missing = [n for n in names if n not in self.column]
        if missing:
            raise ValueError(f"the package has no action dims {missing}; it "
                             f"names {sorted(self.column)}")
        return [self.column[n] for n in names]

    def _take(self, rows, names):
        rows = np.asarray(rows, dtype=np.float32)
        if rows.shape[-1] != self.action_dim:
            raise ValueError(f"rows are {rows.shape[-1]} wide, expected the "
                             f"{self.action_dim}-wide transport row")
        return rows[..., self._columns(names)]

    def single_arm(self, rows, arm=None):
        """(..., action_dim) -> (..., 7) [dp(3), drho(3), gripper]. On a
        bimanual package pick arm="left" or "right"."""
        if arm is None:
            return self._take(rows, ARM_DIMS)
        if arm not in ("left", "right"):
            raise ValueError(f"arm={arm!r}; use 'left' or 'right'")
        return self._take(rows, [f"{arm}.{d}" for d in ARM_DIMS])

    def bimanual(self, rows):
        """(..., action_dim) -> (..., 14) [left 7, right 7]."""
        return self._take(rows, [f"{side}.{d}" for side in ("left", "right")
                                 for d in ARM_DIMS])

    def to_transport(self, actions, names):
        """The inverse: (..., len(names)) -> (..., action_dim), zeros
        elsewhere (for replaying recorded actions through the same path)."""
        actions = np.asarray(actions, dtype=np.float32)
        out = np.zeros(actions.shape[:-1] + (self.action_dim,), np.float32)
        out[..., self._columns(names)] = actions
        return out


CHUNK_LAYOUTS = ("physical", "raw", "single_arm", "bimanual")


class ChunkRows:
    """The rows a chunk's actions are executed as, in one of CHUNK_LAYOUTS:
    "physical" (result.actions' columns), "raw" (the 32-wide row),
    "single_arm" (7) or "bimanual" (14), mapped by dim names (an
    ActionLayout built from the first result)."""

    def __init__(self, layout, arm=None):
        if layout not in CHUNK_LAYOUTS:
            raise ValueError(f"layout={layout!r}")
        self.layout, self.arm = layout, arm
        self._adapter = None

    def __call__(self, result):
        if self.layout == "physical":
            return result.actions
        if self.layout == "raw":
            return result.raw_actions
        if self._adapter is None:
            self._adapter = ActionLayout(result.physical_dims,
                                         result.dim_names,
                                         result.raw_actions.shape[1])
        if self.layout == "single_arm":
            return self._adapter.single_arm(result.raw_actions, self.arm)
        return self._adapter.bimanual(result.raw_actions)
