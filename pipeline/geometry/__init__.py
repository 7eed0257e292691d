"""Surfaces and their differential geometry (no I/O)."""
