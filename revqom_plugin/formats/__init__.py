"""File formats shared by the simulator and the OpenCOOD bridge: YAML files and the DAIR-V2X-C layout.

numpy and PyYAML only (no torch, no OpenCOOD), so :mod:`revqom_plugin.sim` and
:mod:`revqom_plugin.opencood.datasets` read and write the same files the same way.
"""
