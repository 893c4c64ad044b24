"""Write OpenCOOD main's state-dict key lists for V2X-ViT, CoBEVT and Where2comm as test data.

Run with a Python environment where ``opencood`` is OpenCOOD **main installed from source**
(``pip install -e`` of a checkout of https://github.com/DerrickXuNu/OpenCOOD; opencoodx
from PyPI lacks these models), from the repository root::

    REVQOM_OPENCOOD_SRC=/path/to/OpenCOOD /path/to/venv_main/bin/python \
        tests/support/dump_main_state_dicts.py [--out tests/data/opencood_main_state_dicts]

``REVQOM_OPENCOOD_SRC`` (or ``--opencood-src``) is the checkout's root: the ``model.args``
come from its shipped hypes files ``opencood/hypes_yaml/point_pillar_v2xvit.yaml``,
``point_pillar_cobevt.yaml`` and ``point_pillar_where2comm.yaml`` (read with main's own
``load_yaml``, which adds ``point_pillar_scatter.grid_size``), as they are ("shipped")
and in a few smaller variants (:data:`CONFIGS`: smaller grids, a compressor, other
structural options). For each config, main's own model class (``PointPillarTransformer``,
``PointPillarCoBEVT``, ``PointPillarWhere2comm``) is built and one JSON file is written::

    {"config": name, "core_method": ..., "class": ..., "source": hypes file, "changes": [...],
     "forward": true if tests/test_main_parameter_names.py runs both models on it,
     "args": model.args (JSON), "state_dict": [[key, shape], ...] in main's order,
     "dtypes": {key: dtype} for entries that are not float32, "num_parameters": int}

Only names and shapes of main's tensors are stored (no code, no values). The files are read
by tests/test_main_parameter_names.py (which builds our classes from ``args`` and compares).
"""

from __future__ import annotations

import argparse
import copy
import importlib
import json
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[2]
DEFAULT_OUT = REPO / "tests" / "data" / "opencood_main_state_dicts"

#: core_method -> (class name, main's hypes file)
MODELS = {
    "point_pillar_transformer": ("PointPillarTransformer", "point_pillar_v2xvit.yaml"),
    "point_pillar_cobevt": ("PointPillarCoBEVT", "point_pillar_cobevt.yaml"),
    "point_pillar_where2comm": ("PointPillarWhere2comm", "point_pillar_where2comm.yaml"),
}


def jsonable(value: Any) -> Any:
    """numpy arrays and scalars -> lists and numbers, recursively."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


def set_grid(args: dict, lidar_range: list[float]) -> None:
    """A smaller lidar range and the grid_size main's ``load_point_pillar_params`` would compute."""
    args["lidar_range"] = list(lidar_range)
    voxel = np.array(args["voxel_size"], dtype=np.float64)
    size = (np.array(lidar_range[3:6]) - np.array(lidar_range[0:3])) / voxel
    args["point_pillar_scatter"]["grid_size"] = np.round(size).astype(np.int64).tolist()


# 128 x 64 pillars of 0.4 m -> 32 x 16 fused map at stride 4 (divisible by windows 4, 8, 16)
SMALL_RANGE = [-25.6, -12.8, -3.0, 25.6, 12.8, 1.0]


def v2xvit_small(args: dict) -> list[str]:
    set_grid(args, SMALL_RANGE)
    args["max_cav"] = 3
    args["compression"] = 2
    return ["lidar_range 51.2 x 25.6 m (128 x 64 pillars, 32 x 16 fused map)", "max_cav 3", "compression 2"]


def v2xvit_variants(args: dict) -> list[str]:
    set_grid(args, SMALL_RANGE)
    args["max_cav"] = 3
    encoder = args["transformer"]["encoder"]
    encoder.update(num_blocks=2, depth=1, use_roi_mask=False, use_RTE=False)
    encoder["cav_att_config"].update(use_hetero=False, use_RTE=False)
    encoder["pwindow_att_config"].update(heads=[16, 8], dim_head=[16, 32], window_size=[4, 8],
                                         relative_pos_embedding=False, fusion_method="naive")
    return ["lidar_range 51.2 x 25.6 m", "max_cav 3", "num_blocks 2, depth 1", "use_roi_mask false",
            "use_RTE false", "use_hetero false (CavAttention)", "windows [4, 8], heads [16, 8], dim_head [16, 32]",
            "relative_pos_embedding false", "fusion_method naive"]


def cobevt_small(args: dict) -> list[str]:
    set_grid(args, SMALL_RANGE)
    args["max_cav"] = 3
    args["fax_fusion"]["agent_size"] = 3
    args["compression"] = 2
    return ["lidar_range 51.2 x 25.6 m (32 x 16 fused map)", "max_cav = agent_size = 3", "compression 2"]


def cobevt_nomask(args: dict) -> list[str]:
    set_grid(args, SMALL_RANGE)
    args["fax_fusion"].update(mask=False, depth=2)
    return ["lidar_range 51.2 x 25.6 m", "fax_fusion.mask false (main's SwapFusionBlock)", "depth 2"]


def where2comm_single(args: dict) -> list[str]:
    set_grid(args, SMALL_RANGE)
    args["max_cav"] = 3
    args["where2comm_fusion"]["multi_scale"] = False
    args["compression"] = 2
    return ["lidar_range 51.2 x 25.6 m", "max_cav 3", "multi_scale false", "compression 2"]


def where2comm_multi(args: dict) -> list[str]:
    set_grid(args, SMALL_RANGE)
    args["max_cav"] = 3
    del args["where2comm_fusion"]["communication"]["gaussian_smooth"]
    return ["lidar_range 51.2 x 25.6 m", "max_cav 3", "multi_scale true", "no gaussian_smooth"]


def unchanged(args: dict) -> list[str]:
    return []


#: config name -> (core_method, change to main's args, run forward in the numerical test)
CONFIGS: dict[str, tuple[str, Callable[[dict], list[str]], bool]] = {
    "point_pillar_transformer_shipped": ("point_pillar_transformer", unchanged, False),
    "point_pillar_transformer_small": ("point_pillar_transformer", v2xvit_small, True),
    "point_pillar_transformer_variants": ("point_pillar_transformer", v2xvit_variants, True),
    "point_pillar_cobevt_shipped": ("point_pillar_cobevt", unchanged, False),
    "point_pillar_cobevt_small": ("point_pillar_cobevt", cobevt_small, True),
    "point_pillar_cobevt_nomask": ("point_pillar_cobevt", cobevt_nomask, True),
    "point_pillar_where2comm_shipped": ("point_pillar_where2comm", unchanged, False),
    "point_pillar_where2comm_single_scale": ("point_pillar_where2comm", where2comm_single, True),
    "point_pillar_where2comm_multi_scale": ("point_pillar_where2comm", where2comm_multi, True),
}


def main_model_class(core_method: str) -> type:
    """Main's own class (refuses ours, i.e. a module registered by revqom_plugin)."""
    module = importlib.import_module(f"opencood.models.{core_method}")
    if getattr(module, "__revqom_provided__", False):
        raise SystemExit(f"opencood.models.{core_method} is revqom_plugin's, not OpenCOOD main's")
    return getattr(module, MODELS[core_method][0])


def state_dict_entries(model: torch.nn.Module) -> tuple[list[list[Any]], dict[str, str]]:
    entries, dtypes = [], {}
    for key, tensor in model.state_dict().items():
        entries.append([key, list(tensor.shape)])
        if tensor.dtype != torch.float32:
            dtypes[key] = str(tensor.dtype).replace("torch.", "")
    return entries, dtypes


def dump(src: Path, out: Path) -> list[Path]:
    import opencood
    from opencood.hypes_yaml.yaml_utils import load_yaml

    if not Path(opencood.__file__).resolve().is_relative_to(src.resolve()):
        raise SystemExit(f"the imported opencood ({opencood.__file__}) is not the one under {src}")
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for name, (core_method, change, forward) in CONFIGS.items():
        class_name, hypes_file = MODELS[core_method]
        hypes = load_yaml(str(src / "opencood" / "hypes_yaml" / hypes_file))
        assert hypes["model"]["core_method"] == core_method, hypes_file
        args = jsonable(copy.deepcopy(hypes["model"]["args"]))
        changes = change(args)
        torch.manual_seed(0)
        model = main_model_class(core_method)(copy.deepcopy(args))
        entries, dtypes = state_dict_entries(model)
        record = {
            "config": name, "core_method": core_method, "class": class_name,
            "source": f"OpenCOOD main opencood/hypes_yaml/{hypes_file}, model.args", "changes": changes,
            "forward": forward, "args": args, "state_dict": entries, "dtypes": dtypes,
            "num_parameters": sum(p.numel() for p in model.parameters()),
        }
        path = out / f"{name}.json"
        path.write_text(json.dumps(record, indent=1) + "\n")
        written.append(path)
        print(f"{path.relative_to(REPO) if path.is_relative_to(REPO) else path}: {len(entries)} entries")
    return written


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--opencood-src", type=Path, default=os.environ.get("REVQOM_OPENCOOD_SRC"),
                        help="root of an OpenCOOD main checkout (default: $REVQOM_OPENCOOD_SRC)")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    ns = parser.parse_args(argv)
    if ns.opencood_src is None:
        parser.error("give --opencood-src or set REVQOM_OPENCOOD_SRC")
    dump(ns.opencood_src, ns.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
