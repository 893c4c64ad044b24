"""Fusion modules of the OpenCOOD-main models this package provides (same module names as main)."""
