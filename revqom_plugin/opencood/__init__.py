"""Everything that touches OpenCOOD.

Import nothing heavy here: OpenCOOD is an optional dependency. Call
``revqom_plugin.opencood.compat.apply_compat_shims()`` before importing ``opencood``
modules; see that module for the workarounds needed by old OpenCOOD snapshots.
"""
