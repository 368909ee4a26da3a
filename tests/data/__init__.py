"""Tests of lightproto.data (their REAL275 / CAMERA25 fixture files: lightproto.testing.nocs_files)."""
