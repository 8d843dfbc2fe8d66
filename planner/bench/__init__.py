"""Benchmarks: scripts that print numbers (timings are measured here, never asserted in tests)."""
