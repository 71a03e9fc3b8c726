from __future__ import annotations

import numpy as np


def pattern(i: int, shape: tuple[int, ...], dtype: str) -> np.ndarray:
    """A deterministic, sample-specific array, so a read-back can be checked bit-exact."""
    size = int(np.prod(shape))
    base = (np.arange(size, dtype=np.int64) * 7 + i * 131) % (256 if dtype == "u1" else 4096)
    return base.reshape(shape).astype(dtype)


