"""Chosen entries of one live MjData's fields, copied out in one numpy call.

The GTTP environment evaluates its reward and observation for its one state in Python
floats (`gttp_reward.OneState`, `Embodiment.proprio_one`), where a numpy call costs more
than the arithmetic on its handful of numbers: reading a step's ~130 inputs from eight
MjData arrays through views, `tolist` calls and picking rows cost ~15 µs. MuJoCo
allocates all of an MjData's fields (not its arena) in one buffer (`mjData.buffer`), so
`DataGather` makes one flat float64 view spanning the fields it reads, once, and a step's
inputs are then one `take` of precomputed positions and one `tolist`, in the order the
consumers read them. Only copies: the values are MjData's bits.
"""

from __future__ import annotations

import ctypes
from typing import Sequence

import mujoco
import numpy as np

Entry = tuple[str, Sequence[int]]  # (MjData field, rows of it: its first index)


class DataGather:
    """Copies `entries` of one MjData's fields, in order, as one flat list of floats."""

    def __init__(self, data: mujoco.MjData, entries: Sequence[Entry]):
        self.data = data  # keeps the memory the view reads alive
        arrays = {name: getattr(data, name) for name, _ in entries}
        for name, array in arrays.items():
            if array.dtype != np.float64 or not array.flags.c_contiguous:
                raise ValueError(f"MjData.{name} is not a contiguous float64 array")
        start = min(a.ctypes.data for a in arrays.values())
        stop = max(a.ctypes.data + a.nbytes for a in arrays.values())
        if stop - start > data.nbuffer:  # then the fields are not all in mjData.buffer
            raise ValueError("the fields read do not lie in one MjData buffer")
        span = (ctypes.c_double * ((stop - start) // 8)).from_address(start)
        self._span = np.frombuffer(span, dtype=np.float64)
        index = []
        for name, rows in entries:
            array = arrays[name]
            width = int(np.prod(array.shape[1:], dtype=int))
            first = (array.ctypes.data - start) // 8
            rows = np.asarray(rows, dtype=int).reshape(-1)
            index.append(first + (rows[:, None] * width + np.arange(width)).reshape(-1))
        self._index = np.concatenate(index) if index else np.zeros(0, dtype=int)
        self.sizes = [len(i) for i in index]  # values per entry

    def read(self) -> list[float]:
        return self._span.take(self._index).tolist()
