"""Tests of lightproto.data (a package so its helper module `fixtures` has a unique name)."""
