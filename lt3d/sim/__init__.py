"""Synthetic detection-table worlds: long-tailed GT, ego poses, cameras and simulated detectors.

Table-level simulation (no sensors): used by the quick-start demo, the tests and the benchmarks.
"""
