"""Tests of lightproto.metrics (a package so its helper modules have unique names)."""
