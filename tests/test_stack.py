"""revqom_plugin.opencood.stack: the registry, the scheduler and the evaluation range on either OpenCOOD API."""

from __future__ import annotations

import math
import sys
import types
from pathlib import Path
from typing import Any

import pytest
import torch


opencood = pytest.importorskip("opencood")

from revqom_plugin.opencood.shims import apply_compat_shims  # noqa: E402
from revqom_plugin.opencood.stack import (  # noqa: E402
    WarmupCosineLR,
    create_opencood_loss,
    create_opencood_model,
    evaluation_gt_range,
    setup_lr_scheduler,
)
from revqom_plugin.opencood.stack.signatures import accepts_positional  # noqa: E402

SHIPPED_HYPES = Path(opencood.__file__).parent / "hypes_yaml"


@pytest.fixture(scope="module", autouse=True)
def _shims() -> list[str]:
    return apply_compat_shims()


def _shipped_hypes(name: str = "point_pillar_intermediate_fusion.yaml") -> dict:
    from opencood.hypes_yaml.yaml_utils import load_yaml

    return load_yaml(str(SHIPPED_HYPES / name))


def _fake_registry(monkeypatch: pytest.MonkeyPatch, package: str, name: str, **attrs) -> None:
    module = types.ModuleType(f"{package}.{name}")
    vars(module).update(attrs)
    monkeypatch.setitem(sys.modules, f"{package}.{name}", module)


def test_create_opencood_model_unknown_core_method(monkeypatch: pytest.MonkeyPatch) -> None:
    hypes = _shipped_hypes()
    hypes["model"]["core_method"] = "no_such_model"
    with pytest.raises(ValueError, match=r"model\.core_method 'no_such_model'"):
        create_opencood_model(hypes)
    # module exists but has no matching class: OpenCOOD itself calls exit(0) here
    _fake_registry(monkeypatch, "opencood.models", "empty_model")
    hypes["model"]["core_method"] = "empty_model"
    with pytest.raises(ValueError, match=r"model\.core_method 'empty_model'"):
        create_opencood_model(hypes)

    class ExitingModel:
        def __init__(self, args):
            sys.exit("Unknown bbx order.")

    _fake_registry(monkeypatch, "opencood.models", "exiting_model", ExitingModel=ExitingModel)
    hypes["model"]["core_method"] = "exiting_model"
    with pytest.raises(ValueError, match=r"sys\.exit"):
        create_opencood_model(hypes)


def test_create_opencood_model_and_loss_build_stock_classes(monkeypatch: pytest.MonkeyPatch) -> None:
    hypes = _shipped_hypes()
    assert type(create_opencood_model(hypes)).__name__ == "PointPillarIntermediate"
    assert type(create_opencood_loss(hypes)).__name__ == "PointPillarLoss"
    hypes["loss"]["core_method"] = "no_such_loss"
    with pytest.raises(ValueError, match=r"loss\.core_method 'no_such_loss'"):
        create_opencood_loss(hypes)
    _fake_registry(monkeypatch, "opencood.loss", "empty_loss")
    hypes["loss"]["core_method"] = "empty_loss"
    with pytest.raises(ValueError, match=r"loss\.core_method 'empty_loss'"):
        create_opencood_loss(hypes)


def test_setup_lr_scheduler_opencoodx_and_main_signatures(monkeypatch: pytest.MonkeyPatch) -> None:
    from opencood.tools import train_utils

    hypes = _shipped_hypes()
    optimizer = train_utils.setup_optimizer(hypes, torch.nn.Linear(2, 2))
    scheduler = setup_lr_scheduler(hypes, optimizer, n_iter_per_epoch=7)
    assert isinstance(scheduler, torch.optim.lr_scheduler.MultiStepLR)
    assert dict(scheduler.milestones) == {10: 1, 15: 1} and scheduler.gamma == 0.1

    if not accepts_positional(train_utils.setup_lr_schedular, 3):
        hypes["lr_scheduler"]["core_method"] = "no_such_schedule"
        with pytest.raises(ValueError, match="no_such_schedule"):
            setup_lr_scheduler(hypes, optimizer, 7)

    calls = []
    monkeypatch.setattr(train_utils, "setup_lr_schedular",
                        lambda h, opt, n_iter_per_epoch: calls.append(n_iter_per_epoch) or "sched")
    assert setup_lr_scheduler(hypes, optimizer, 7) == "sched" and calls == [7]


def _fallback_cosine(schedule: dict, n_iter_per_epoch: int) -> tuple[dict, torch.optim.Optimizer, Any]:
    """Hypes with ``schedule`` as a cosineannealwarm block, an Adam at lr 1e-3 and the
    plug-in's scheduler for it (skips when the installed OpenCOOD has its own)."""
    from opencood.tools import train_utils

    if accepts_positional(train_utils.setup_lr_schedular, 3):
        pytest.skip("the installed OpenCOOD has its own cosineannealwarm")
    hypes = _shipped_hypes()
    hypes["lr_scheduler"] = {"core_method": "cosineannealwarm", **schedule}
    optimizer = torch.optim.Adam(torch.nn.Linear(2, 2).parameters(), lr=1e-3)
    return hypes, optimizer, setup_lr_scheduler(hypes, optimizer, n_iter_per_epoch)


def test_cosineannealwarm_fallback_follows_the_timm_schedule() -> None:
    hypes, optimizer, scheduler = _fallback_cosine(  # 50 steps, 10 warm-up
        {"epoches": 10, "warmup_lr": 2e-4, "warmup_epoches": 2, "lr_min": 2e-5}, n_iter_per_epoch=5)
    assert isinstance(scheduler, WarmupCosineLR)
    lr = lambda: optimizer.param_groups[0]["lr"]  # noqa: E731
    assert lr() == pytest.approx(2e-4)
    scheduler.step_update(5)
    assert lr() == pytest.approx(2e-4 + 0.5 * (1e-3 - 2e-4))
    scheduler.step_update(25)
    assert lr() == pytest.approx(2e-5 + 0.5 * (1e-3 - 2e-5) * (1 + math.cos(math.pi * 25 / 50)))
    scheduler.step_update(60)
    assert lr() == pytest.approx(2e-5)
    state = scheduler.state_dict()
    other = setup_lr_scheduler(hypes, torch.optim.Adam(torch.nn.Linear(2, 2).parameters(), lr=1e-3), 5)
    other.load_state_dict(state)
    assert other.optimizer.param_groups[0]["lr"] == pytest.approx(2e-5)




def test_evaluation_gt_range_scores_on_the_hypes_range(_shims: list[str]) -> None:
    from opencood.data_utils import datasets
    from opencood.utils import box_utils

    original = list(datasets.GT_RANGE)
    # corners of two boxes: one at x = 30 m, one at x = 100 m (inside OPV2V's range only)
    centres = torch.tensor([[30.0, 0, -1, 1.5, 1.8, 4.5, 0], [100.0, 0, -1, 1.5, 1.8, 4.5, 0]])
    corners = box_utils.boxes_to_corners_3d(centres, order="hwl")[None]
    assert box_utils.get_mask_for_boxes_within_range_torch(corners[0]).tolist() == [True, True]
    # without postprocess.gt_range OpenCOOD's own range stays (as OpenCOOD's tools score)
    with evaluation_gt_range({"preprocess": {"cav_lidar_range": [-48, -48, -3, 48, 48, 1]}, "postprocess": {}}) as used:
        assert used == original == datasets.GT_RANGE
    hypes = {"preprocess": {"cav_lidar_range": [-140, -40, -3, 140, 40, 1]},
             "postprocess": {"gt_range": [-48, -48, -3, 48, 48, 1]}}
    with evaluation_gt_range(hypes) as used:
        assert used == [-48.0, -48.0, -3.0, 48.0, 48.0, 1.0] == datasets.GT_RANGE
        assert box_utils.get_mask_for_boxes_within_range_torch(corners[0]).tolist() == [True, False]
    assert datasets.GT_RANGE == original
    with pytest.raises(RuntimeError), evaluation_gt_range({"postprocess": {"gt_range": [-10, -10, -3, 10, 10, 1]}}):
        assert datasets.GT_RANGE[0] == -10.0
        raise RuntimeError("restored even on errors")
    assert datasets.GT_RANGE == original
    with pytest.raises(ValueError, match="6 numbers"), evaluation_gt_range({"postprocess": {"gt_range": [1, 2]}}):
        pass


def test_cosineannealwarm_takes_a_fraction_of_an_epoch_of_warm_up() -> None:
    _, optimizer, scheduler = _fallback_cosine(
        {"epoches": 1, "warmup_lr": 1e-5, "warmup_epoches": 0.25, "lr_min": 1e-5}, n_iter_per_epoch=100)
    assert scheduler.warmup_steps == 25 and scheduler.total_steps == 100
    scheduler.step_update(10)
    assert optimizer.param_groups[0]["lr"] == pytest.approx(1e-5 + 10 * (1e-3 - 1e-5) / 25)



# --------------------------------------------------------------------------- shim 4


