"""Array type aliases shared by every module (the bottom of the import graph: numpy only)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["F64"]

#: A float64 numpy array; the docstring of each function gives its shape and units.
F64 = NDArray[np.float64]
