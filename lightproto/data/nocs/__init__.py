"""REAL275 / CAMERA25 / SynthNOCS data in the NOCS on-disk layout: one reader, one writer.

The package has one job per module, and its modules import one way only
(``layout`` <- ``read``, ``write`` <- ``dataset``):

- :mod:`.layout`: the layout itself (the file table, split lists, file naming, the
  dataset cameras, what makes a sample complete) and the label checks the reader and
  the writer share;
- :mod:`.read`: reading and decoding one image's files, ``_label.pkl`` through the
  restricted unpickler;
- :mod:`.write`: :func:`write_sample`, every file written atomically;
- :mod:`.dataset`: :class:`NOCSSample`, :func:`read_sample` and the lazy :class:`NOCSDataset`.

Every name is re-exported here, so ``from lightproto.data.nocs import X`` is the import
path to use.
"""

from __future__ import annotations

from .dataset import NOCSDataset, NOCSSample, read_sample
from .layout import (
    BACKGROUND_ID,
    CAMERA25_CAMERA,
    CAMERA_FILE,
    FILE_SUFFIXES,
    REAL275_CAMERA,
    SPLITS,
    bboxes_from_instance_map,
    camera_for_path,
    is_complete,
    list_split,
)
from .read import decode_depth, decode_nocs, read_camera_file
from .write import encode_nocs, write_camera_file, write_sample

__all__ = [
    "NOCSSample",
    "NOCSDataset",
    "read_sample",
    "write_sample",
    "is_complete",
    "list_split",
    "camera_for_path",
    "CAMERA_FILE",
    "read_camera_file",
    "write_camera_file",
    "encode_nocs",
    "decode_nocs",
    "decode_depth",
    "bboxes_from_instance_map",
    "REAL275_CAMERA",
    "CAMERA25_CAMERA",
    "SPLITS",
    "FILE_SUFFIXES",
    "BACKGROUND_ID",
]
