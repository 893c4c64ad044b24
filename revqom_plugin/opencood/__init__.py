"""Everything that touches OpenCOOD (see docs/architecture.md for what each module may import).

Import nothing heavy here: OpenCOOD is an optional dependency. Call
``revqom_plugin.opencood.shims.apply_compat_shims()`` before importing ``opencood``
modules; :mod:`.shims` holds the workarounds for old OpenCOOD snapshots on today's
stack, :mod:`.stack` the adapters for the differences between OpenCOOD's APIs.
"""
