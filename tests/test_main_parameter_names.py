"""Our V2X-ViT, CoBEVT and Where2comm copies have OpenCOOD main's state-dict keys and shapes.

The data: ``tests/data/opencood_main_state_dicts/*.json``, one file per configuration,
written by ``tests/support/dump_main_state_dicts.py`` from OpenCOOD main's own classes
(``model.args`` from main's shipped hypes files, as shipped and in smaller variants), with
main's ordered list of ``[state-dict key, shape]`` (buffers included) and the dtypes that
are not float32.

* Default suite (any OpenCOOD, opencoodx included): our class built from the stored
  ``args`` has exactly main's state dict: the same keys **in the same order**, the same
  shapes and dtypes, the same parameter count.
* Opt-in numerical check (:func:`test_same_outputs_as_main`): only where
  ``REVQOM_OPENCOOD_SRC`` points at an OpenCOOD main checkout and ``opencood`` imports
  from it (e.g. ``REVQOM_OPENCOOD_SRC=/path/to/OpenCOOD venv_main/bin/python -m pytest
  -q tests/test_main_parameter_names.py``): main's weights load strictly into ours and
  ours into main's, and both give the same ``psm`` / ``rm`` (and Where2comm's ``com``)
  on the same synthetic batch in eval mode.
"""

from __future__ import annotations

import copy
import importlib
import importlib.util
import json
import os
from pathlib import Path
from typing import Any

import pytest
import torch

pytest.importorskip("opencood")

from support.batches import synthetic_pillars  # noqa: E402

from revqom_plugin.opencood.shims import apply_compat_shims  # noqa: E402

apply_compat_shims()

DATA = Path(__file__).resolve().parent / "data" / "opencood_main_state_dicts"
RECORDS = sorted(DATA.glob("*.json"))
MAIN_SRC_ENV = "REVQOM_OPENCOOD_SRC"

#: core_method -> our module, class
OURS = {
    "point_pillar_transformer": ("revqom_plugin.opencood.models.point_pillar_transformer", "PointPillarTransformer"),
    "point_pillar_cobevt": ("revqom_plugin.opencood.models.point_pillar_cobevt", "PointPillarCoBEVT"),
    "point_pillar_where2comm": ("revqom_plugin.opencood.models.point_pillar_where2comm", "PointPillarWhere2comm"),
}


def load_record(path: Path) -> dict[str, Any]:
    return json.loads(path.read_text())


def build_ours(record: dict[str, Any], **fusion_over: Any) -> torch.nn.Module:
    module_name, class_name = OURS[record["core_method"]]
    args = copy.deepcopy(record["args"])
    if fusion_over:
        args["fax_fusion"].update(fusion_over)
    return getattr(importlib.import_module(module_name), class_name)(args)


def state_entries(model: torch.nn.Module) -> list[list[Any]]:
    return [[key, list(value.shape)] for key, value in model.state_dict().items()]


# --------------------------------------------------------------------------------------
# default suite: key lists
# --------------------------------------------------------------------------------------


def test_the_data_covers_every_model_and_where2comm_scale() -> None:
    records = [load_record(p) for p in RECORDS]
    assert {r["core_method"] for r in records} == set(OURS)
    scales = {r["args"]["where2comm_fusion"]["multi_scale"] for r in records
              if r["core_method"] == "point_pillar_where2comm"}
    assert scales == {True, False}
    assert all(r["config"] == p.stem for r, p in zip(records, RECORDS))
    shipped = {r["core_method"] for r in records if r["config"].endswith("_shipped")}
    assert shipped == set(OURS), "main's shipped args themselves are part of the data"


@pytest.mark.parametrize("path", RECORDS, ids=[p.stem for p in RECORDS])
def test_state_dict_keys_shapes_and_order_are_main_s(path: Path) -> None:
    record = load_record(path)
    torch.manual_seed(0)
    model = build_ours(record)
    ours = state_entries(model)
    main = record["state_dict"]
    ours_keys, main_keys = [k for k, _ in ours], [k for k, _ in main]
    missing = [k for k in main_keys if k not in set(ours_keys)]
    unexpected = [k for k in ours_keys if k not in set(main_keys)]
    assert not missing and not unexpected, f"missing {missing[:10]}, unexpected {unexpected[:10]}"
    wrong_shapes = {k: (s, dict(main)[k]) for k, s in ours if s != dict(main)[k]}
    assert not wrong_shapes, f"shapes differ (ours, main): {wrong_shapes}"
    assert ours_keys == main_keys, "same keys and shapes but in another order"
    dtypes = {k: str(v.dtype).replace("torch.", "") for k, v in model.state_dict().items() if v.dtype != torch.float32}
    assert dtypes == record["dtypes"]
    assert sum(p.numel() for p in model.parameters()) == record["num_parameters"]
    # and a state dict with main's keys loads strictly
    model.load_state_dict(model.state_dict(), strict=True)


# --------------------------------------------------------------------------------------
# opt-in: same outputs as OpenCOOD main's own classes
# --------------------------------------------------------------------------------------


def _main_source() -> Path | None:
    """OpenCOOD main's checkout, if REVQOM_OPENCOOD_SRC names it and opencood imports from it."""
    src = os.environ.get(MAIN_SRC_ENV)
    if not src:
        return None
    import opencood

    root = Path(src).resolve()
    if not Path(opencood.__file__).resolve().is_relative_to(root):
        return None
    if not (root / "opencood" / "models" / "point_pillar_transformer.py").is_file():
        return None
    return root


MAIN_SRC = _main_source()
requires_main = pytest.mark.skipif(
    MAIN_SRC is None,
    reason=f"needs {MAIN_SRC_ENV}=<OpenCOOD main checkout> and opencood imported from it")
FORWARD_RECORDS = [p for p in RECORDS if load_record(p)["forward"]]


def main_class(core_method: str) -> type:
    """Main's own class, loaded from its source file (whatever sys.modules holds for the name)."""
    assert MAIN_SRC is not None
    path = MAIN_SRC / "opencood" / "models" / f"{core_method}.py"
    spec = importlib.util.spec_from_file_location(f"_opencood_main_{core_method}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return getattr(module, OURS[core_method][1])


def synthetic_batch(args: dict[str, Any], record_len: list[int], seed: int,
                    whole_pixel_shift: bool = True) -> dict[str, Any]:
    """Random pillars over the whole grid of ``args`` and, for V2X-ViT, priors and corrections.

    Corrections: collaborator 1 moved by (2, -1) pixels (``whole_pixel_shift``; else by
    (0.5, -0.25)), collaborator 2 by (-0.5, 0.25) pixels; no rotation (main rotates about
    (W/2, H/2), we about the true centre ((W-1)/2, (H-1)/2), see docs/models.md).
    """
    nx, ny, _ = args["point_pillar_scatter"]["grid_size"]
    vx, vy, _ = args["voxel_size"]
    b, max_cav = len(record_len), int(args["max_cav"])
    batch = synthetic_pillars(record_len, grid=(nx, ny), pillars=300, points=8, voxel=(vx, vy), seed=seed,
                              max_cav=max_cav, origin=(args["lidar_range"][0], args["lidar_range"][1]))
    batch["processed_lidar"]["voxel_num_points"] = batch["processed_lidar"]["voxel_num_points"].int()
    gen = torch.Generator().manual_seed(seed + 1)
    prior = torch.zeros(b, max_cav, 3)
    correction = torch.eye(4).repeat(b, max_cav, 1, 1)
    pixel = vx * 4  # metres per fused-map pixel (sttf.downsample_rate 4)
    for i, n in enumerate(record_len):
        prior[i, :n, 0] = torch.rand(n, generator=gen)  # velocity / 30
        prior[i, 1:n, 1] = torch.randint(0, 4, (n - 1,), generator=gen).float()  # delay in frames
        if n > 1:
            prior[i, n - 1, 2] = 1.0  # the last collaborator is infrastructure
            shift = [2.0, -1.0] if whole_pixel_shift else [0.5, -0.25]
            correction[i, 1, :2, 3] = torch.tensor(shift) * pixel
        if n > 2:
            correction[i, 2, :2, 3] = torch.tensor([-0.5 * pixel, 0.25 * pixel])  # sub-pixel shift
    batch["prior_encoding"] = prior
    batch["spatial_correction_matrix"] = correction
    return batch


def perturbed(state: dict[str, torch.Tensor], seed: int) -> dict[str, torch.Tensor]:
    """Every floating-point entry changed at random (BatchNorm variances kept positive)."""
    gen = torch.Generator().manual_seed(seed)
    out = {}
    for key, value in state.items():
        if not value.is_floating_point():
            out[key] = value.clone()
        elif key.endswith("running_var"):
            out[key] = value * torch.exp(0.2 * torch.randn(value.shape, generator=gen))
        else:
            out[key] = value + 0.05 * torch.randn(value.shape, generator=gen)
    return out


#: the largest difference allowed between main's and our outputs (float32, eval mode), relative
#: to the largest output magnitude: max |ours - main| <= REL_TOL * max |main|
REL_TOL = 1e-5


def compare(main: torch.nn.Module, ours: torch.nn.Module, batch: dict[str, Any]) -> dict[str, float]:
    main.eval()
    ours.eval()
    with torch.no_grad():
        expected, actual = main(copy.deepcopy(batch)), ours(copy.deepcopy(batch))
    diffs = {}
    for key in ("psm", "rm"):
        assert actual[key].shape == expected[key].shape, key
        assert torch.isfinite(expected[key]).all() and torch.isfinite(actual[key]).all(), key
        diff, scale = float((actual[key] - expected[key]).abs().max()), float(expected[key].abs().max())
        diffs[key] = diff
        diffs[f"{key}_scale"] = scale
        assert diff <= REL_TOL * scale, f"{key}: max |ours - main| = {diff:.3g}, max |main| = {scale:.3g}"
    if "com" in expected:
        diffs["com"] = abs(float(actual["com"]) - float(expected["com"]))
        assert diffs["com"] < 1e-6
    return diffs


@requires_main
@pytest.mark.parametrize("path", FORWARD_RECORDS, ids=[p.stem for p in FORWARD_RECORDS])
def test_same_outputs_as_main(path: Path, record_property: Any) -> None:
    record = load_record(path)
    args = record["args"]
    core = record["core_method"]
    main_cls = main_class(core)
    over = {"agent_reduce": "mean"} if core == "point_pillar_cobevt" else {}  # main's reduction
    max_cav = int(args["max_cav"])
    record_len = [max_cav, max(1, max_cav - 1)]  # the second sample has a padding slot
    # Without the ROI mask, pixels that a whole-pixel shift leaves empty are keys of the agent
    # attention: main's warp leaks up to ~3e-6 of a neighbour into them (ours: exact zeros),
    # which the next LayerNorm amplifies (relative differences ~7e-5); sub-pixel shifts only.
    roi = args.get("transformer", {}).get("encoder", {}).get("use_roi_mask", True)
    batch = synthetic_batch(args, record_len, seed=3, whole_pixel_shift=roi)
    measured = {}

    # main's weights (perturbed at random, BatchNorm statistics included) into ours
    torch.manual_seed(1)
    main = main_cls(copy.deepcopy(args))
    main.load_state_dict(perturbed(main.state_dict(), seed=11), strict=True)
    ours = build_ours(record, **over)
    ours.load_state_dict(main.state_dict(), strict=True)
    if core == "point_pillar_where2comm":  # a threshold that selects part of the map
        main.fusion_net.naive_communication.threshold = ours.fusion_net.naive_communication.threshold = 0.55
    measured["main_into_ours"] = compare(main, ours, batch)

    # ours into main's
    torch.manual_seed(2)
    ours = build_ours(record, **over)
    ours.load_state_dict(perturbed(ours.state_dict(), seed=12), strict=True)
    main = main_cls(copy.deepcopy(args))
    main.load_state_dict(ours.state_dict(), strict=True)
    measured["ours_into_main"] = compare(main, ours, batch)

    if core == "point_pillar_cobevt":  # every slot real: our default reduction is main's too
        full = synthetic_batch(args, [max_cav], seed=4)
        default = build_ours(record)
        default.load_state_dict(main.state_dict(), strict=True)
        measured["default_reduce_all_real"] = compare(main, default, full)
    record_property("max_abs_diff", json.dumps(measured))
    print(f"{record['config']}: max |ours - main| {measured}")
