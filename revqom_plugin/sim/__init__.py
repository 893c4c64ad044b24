"""Synthetic OPV2V-format collaborative LiDAR data: a ray-cast town with traffic.

``python -m revqom_plugin.sim.cli --preset small --out data/synthetic_opv2v`` writes
``<out>/{train,validate,test}/<scenario>/<agent>/<timestamp>.{pcd,yaml}`` and
``<out>/data_protocol.yaml``; see :mod:`revqom_plugin.sim.writer` for the layout.
``--layout dair`` writes the same scenes (ego and roadside unit) in the DAIR-V2X-C
cooperative layout instead (:mod:`revqom_plugin.sim.dair`). See docs/synthetic_data.md.
"""

from .presets import GENERATOR_VERSION, PRESETS, SimConfig, make_preset

__all__ = ["GENERATOR_VERSION", "PRESETS", "SimConfig", "make_preset", "generate_dataset"]


def generate_dataset(*args, **kwargs):  # noqa: D103 - thin lazy wrapper, see dataset.generate_dataset
    from .dataset import generate_dataset as _generate

    return _generate(*args, **kwargs)
