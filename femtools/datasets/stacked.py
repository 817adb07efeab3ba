"""A read-only ``(I, E, n, 3)`` shape tensor assembled lazily from per-tester arrays.

FaceWarehouse stores one ``shape.bs`` per tester. The model build only ever reads the tensor in
vertex slabs, so instead of copying 150 files into one fresh 1 GB array (whose first-touch page
faults dominated the read on small VMs), :class:`TesterStack` maps each file (``np.memmap``,
served from the page cache) and gathers a slab from all testers when indexed. It quacks like the
ndarray the model code expects: ``shape``, ``dtype``, ``ndim``, ``nbytes``, basic indexing, and
``np.asarray`` for a full copy.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np


class TesterStack:
    """``(I, E, n, 3) float32`` tensor over one ``(>=E, n, 3)`` array per tester.

    Parameters
    ----------
    arrays : sequence of (S_i, n, 3) float32 arrays (``np.memmap`` or in-memory), S_i >= E
        Tester ``i``'s shapes, neutral first, in file units.
    n_expressions : int
        ``E``: the first E shapes of each array are used.
    scale : float
        Multiplied into every value read (the unit factor to mm).
    """

    def __init__(self, arrays: Sequence[np.ndarray], n_expressions: int, scale: float = 1.0):
        if not arrays:
            raise ValueError("TesterStack needs at least one tester")
        n = arrays[0].shape[1]
        for a in arrays:
            if a.ndim != 3 or a.shape[1:] != (n, 3) or a.shape[0] < n_expressions:
                raise ValueError(f"tester array of shape {a.shape} does not hold {n_expressions} x {n} x 3")
        self._arrays = [a[:n_expressions] for a in arrays]
        for a in self._arrays:
            if a.flags.writeable:
                a.flags.writeable = False
        self._scale = np.float32(scale)
        self.shape = (len(arrays), int(n_expressions), int(n), 3)
        self.dtype = np.dtype(np.float32)
        self.ndim = 4

    @property
    def nbytes(self) -> int:
        return int(np.prod(self.shape)) * 4

    @property
    def size(self) -> int:
        return int(np.prod(self.shape))

    def __len__(self) -> int:
        return self.shape[0]

    def _scaled(self, a: np.ndarray) -> np.ndarray:
        out = np.array(a, dtype=np.float32)  # always a copy: callers may not write the files
        if self._scale != 1.0:
            out *= self._scale
        return out

    def __getitem__(self, key) -> np.ndarray:
        if not isinstance(key, tuple):
            key = (key,)
        first, rest = key[0], key[1:]
        if isinstance(first, (int, np.integer)):
            return self._scaled(self._arrays[int(first)][rest])
        chosen = range(self.shape[0])[first] if isinstance(first, slice) else np.asarray(first).tolist()
        parts = [self._arrays[i][rest] for i in chosen]
        return self._scaled(np.stack(parts)) if parts else np.empty((0,) + self.shape[1:], np.float32)

    def copy_slab_to(self, out: np.ndarray, vertices) -> np.ndarray:
        """Write ``self[:, :, vertices]`` (scaled) into ``out (I, E, c, 3)`` of any float dtype.

        One cast-copy per tester straight from its file mapping: no stacked temporary.
        """
        for i, a in enumerate(self._arrays):
            np.copyto(out[i], a[:, vertices])
        if self._scale != 1.0:
            out *= self._scale
        return out

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        full = self[:]
        return full if dtype is None else full.astype(dtype, copy=False)

    def __repr__(self) -> str:
        return f"TesterStack(shape={self.shape}, scale={float(self._scale)})"
