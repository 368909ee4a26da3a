"""Shared pytest configuration: tests are seeded, fast and need no network."""

from __future__ import annotations

import os

# One thread keeps timings stable and avoids oversubscription on the 2-core CI machine.
os.environ.setdefault("OMP_NUM_THREADS", "1")
