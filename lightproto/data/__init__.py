"""Datasets in the NOCS on-disk layout (REAL275, CAMERA25, SynthNOCS) and result pickles.

``from lightproto.data import NOCSDataset`` reads any of them; :func:`write_sample`
writes the same layout; :func:`read_results` / :func:`write_result` handle the field's
per-image ``results_*.pkl``. Dataset pickles always load through the restricted
unpickler of :mod:`lightproto.data.safe_pickle`. The scene generator lives in
``lightproto.data.synth`` (imported on its own; this package does not import it).
"""

from __future__ import annotations

from .nocs import NOCSDataset, NOCSSample, is_complete, read_sample, write_sample
from .results import read_results, record_from_sample, result_filename, write_result
from .safe_pickle import safe_load_pickle, safe_loads

__all__ = [
    "NOCSDataset",
    "NOCSSample",
    "read_sample",
    "write_sample",
    "is_complete",
    "read_results",
    "write_result",
    "record_from_sample",
    "result_filename",
    "safe_load_pickle",
    "safe_loads",
]
