"""Multi-agent fusion networks in pure torch, with OpenCOOD main's interfaces and parameter names.

* :mod:`.swap_fusion_modules` - CoBEVT's ``SwapFusionEncoder`` (window and grid attention over agents);
* :mod:`.v2xvit_basic` (with :mod:`.hmsa`, :mod:`.mswin`, :mod:`.split_attn`) - V2X-ViT's ``V2XTransformer``;
* :mod:`.where2comm_attn` - Where2comm's confidence-based selection and attention fusion.

They never import OpenCOOD: the OpenCOOD model classes that use them are in
:mod:`revqom_plugin.opencood.models`.
"""
