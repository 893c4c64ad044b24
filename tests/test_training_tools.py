"""What a user of OpenCOOD expects of the training tools: exact --device, --half, tensorboard
tags, best-validation checkpoints and the checkpoint names of OpenCOOD and HEAL."""

from __future__ import annotations

import copy
import json
import math
import shutil
from pathlib import Path

import pytest
import torch

pytest.importorskip("opencood")

from revqom_plugin.codec import ResidualVQ  # noqa: E402
from revqom_plugin.errors import UsageError  # noqa: E402
from revqom_plugin.opencood import inference, train  # noqa: E402
from revqom_plugin.opencood.batch import autocast_context, gradient_scaler, resolve_device  # noqa: E402
from revqom_plugin.opencood.checkpoint import CheckpointError, resolve_checkpoint  # noqa: E402
from revqom_plugin.opencood.hypes import load_hypes, save_hypes  # noqa: E402
from revqom_plugin.opencood.shims import apply_compat_shims  # noqa: E402

from support.events import read_scalars  # noqa: E402
from support.opv2v import tiny_hypes, write_tiny_opv2v  # noqa: E402


def test_device_names_are_honoured_exactly() -> None:
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device("") == (torch.device("cuda:0") if torch.cuda.is_available() else torch.device("cpu"))
    for bad in ("gpu", "cuda:x", "cpu:1", "cuda:-1"):
        with pytest.raises(UsageError, match="--device"):
            resolve_device(bad)
    if not torch.cuda.is_available():
        for name in ("cuda", "cuda:0", "cuda:1"):
            with pytest.raises(UsageError, match="CUDA is not available"):
                resolve_device(name)
    else:
        count = torch.cuda.device_count()
        assert resolve_device(f"cuda:{count - 1}") == torch.device("cuda", count - 1)
        with pytest.raises(UsageError, match="visible"):
            resolve_device(f"cuda:{count}")


def test_the_quantizer_codes_do_not_depend_on_autocast() -> None:
    torch.manual_seed(0)
    quantizer = ResidualVQ(dim=8, num_stages=3, codebook_size=16).eval()
    z = torch.randn(2, 8, 6, 5)
    with torch.no_grad():
        plain = quantizer(z)
        with autocast_context(torch.device("cpu"), True)():
            mixed = quantizer(z)
    assert torch.equal(plain.indices, mixed.indices)
    assert mixed.quantized.dtype == torch.float32
    assert gradient_scaler(torch.device("cpu"), True) is None  # bfloat16 needs no loss scaling


def _tiny_revqom_hypes(base: Path) -> Path:
    root = base / "data"
    write_tiny_opv2v(root, "train", scenarios=1, frames=4, cavs=2, seed=3)
    write_tiny_opv2v(root, "validate", scenarios=1, frames=2, cavs=2, seed=4)
    hypes = copy.deepcopy(tiny_hypes("point_pillar_fcooper", root))
    hypes["train_params"]["batch_size"] = 1
    hypes["model"]["args"]["compression"] = "revqom"
    hypes["model"]["args"]["revqom"] = {"codebook_size": 16, "num_stages": 2}
    save_hypes(hypes, base / "revqom.yaml")
    return base / "revqom.yaml"


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A tiny ReVQom F-Cooper trained 2 epochs (2 batches each) with validation."""
    apply_compat_shims()
    base = tmp_path_factory.mktemp("training_tools")
    hypes_file = _tiny_revqom_hypes(base)
    model_dir = base / "model"
    assert train.main(["--hypes_yaml", str(hypes_file), "--out", str(model_dir), "--epochs", "2",
                       "--max_batches", "2", "--num_workers", "0", "--device", "cpu", "--log_every", "1"]) == 0
    return {"base": base, "hypes": hypes_file, "model": model_dir}


def test_half_trains_with_bfloat16_autocast_on_cpu(trained: dict[str, Path]) -> None:
    """One step with --half: the loss is computed in bfloat16 (it differs from float32's on
    the same batch), the weights stay float32. (Slow here: this CPU has no native bfloat16.)"""
    runs = {}
    for name, extra in (("float32", []), ("half", ["--half"])):
        model_dir = trained["base"] / f"one_step_{name}"
        assert train.main(["--hypes_yaml", str(trained["hypes"]), "--out", str(model_dir), "--epochs", "1",
                           "--max_batches", "1", "--num_workers", "0", "--device", "cpu", "--no_validation",
                           *extra]) == 0
        runs[name] = read_scalars(model_dir)["Total_loss"][0][1]
        state = torch.load(model_dir / "net_epoch1.pth", weights_only=True)
        assert all(v.dtype != torch.bfloat16 for v in state.values())
    assert math.isfinite(runs["half"]) and runs["half"] != runs["float32"]
    assert runs["half"] == pytest.approx(runs["float32"], rel=0.05)


def test_tensorboard_has_opencood_tags_lr_and_codec_health(trained: dict[str, Path]) -> None:
    scalars = read_scalars(trained["model"])
    for tag in ("Regression_loss", "Confidence_loss", "Total_loss", "Codec_commitment_loss", "lr"):
        assert [step for step, _ in scalars[tag]] == [0, 1, 2, 3], tag
        assert all(math.isfinite(value) for _, value in scalars[tag]), tag
    assert [step for step, _ in scalars["Validate_Loss"]] == [0, 1]
    for stage in range(2):
        perplexity = [value for _, value in scalars[f"Codec/slot0/stage{stage}/perplexity"]]
        assert len(perplexity) == 4 and all(1.0 <= p <= 16.0 for p in perplexity)
        shares = [value for _, value in scalars[f"Codec/slot0/stage{stage}/top_code_share"]]
        assert all(1 / 16 <= s <= 1.0 for s in shares)
    assert {value for _, value in scalars["Codec/slot0/bits_per_pixel"]} == {8.0}  # 2 stages x log2 16
    entropy = [value for _, value in scalars["Codec/slot0/index_entropy_bits_per_pixel"]]
    assert all(0.0 <= e <= 8.0 for e in entropy)
    assert all(value >= 0 for _, value in scalars["Codec/slot0/relative_reconstruction_error"])
    assert not any(tag.startswith("loss/") for tag in scalars)


def test_best_validation_checkpoint_is_written_and_evaluated(trained: dict[str, Path]) -> None:
    model_dir = trained["model"]
    best = list(model_dir.glob("net_epoch_bestval_at*.pth"))
    assert len(best) == 1, best
    validation = [value for _, value in read_scalars(model_dir)["Validate_Loss"]]
    assert best[0].name == f"net_epoch_bestval_at{validation.index(min(validation)) + 1}.pth"
    state = torch.load(model_dir / "train_state_epoch2.pth", weights_only=True)
    assert state["best_validation"] == pytest.approx(min(validation))
    assert inference.main(["--model_dir", str(model_dir), "--epoch", "best", "--num_workers", "0",
                           "--device", "cpu", "--tag", "best"]) == 0
    summary = json.loads((model_dir / "eval_summary_best.json").read_text())
    assert summary["checkpoint"] == best[0].name


def test_checkpoint_names_of_opencood_and_heal(trained: dict[str, Path], tmp_path: Path) -> None:
    model_dir = trained["model"]
    assert resolve_checkpoint(str(model_dir)).endswith("net_epoch2.pth")
    assert resolve_checkpoint(str(model_dir), 1).endswith("net_epoch1.pth")
    with pytest.raises(CheckpointError, match=r"no net_epoch7.pth .*saved epochs: \[1, 2\]"):
        resolve_checkpoint(str(model_dir), 7)
    opencood_dir = tmp_path / "opencood_main"
    opencood_dir.mkdir()
    shutil.copy(model_dir / "net_epoch1.pth", opencood_dir / "net_epoch1.pth")
    shutil.copy(model_dir / "net_epoch2.pth", opencood_dir / "latest.pth")  # OpenCOOD main's name
    assert resolve_checkpoint(str(opencood_dir)).endswith("latest.pth")
    with pytest.raises(CheckpointError, match="best-validation"):
        resolve_checkpoint(str(opencood_dir), "best")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(CheckpointError, match="no checkpoint"):
        resolve_checkpoint(str(empty))


def test_resume_keeps_the_best_validation_loss(trained: dict[str, Path]) -> None:
    model_dir = trained["base"] / "resumed"
    shutil.copytree(trained["model"], model_dir)
    before = torch.load(model_dir / "train_state_epoch2.pth", weights_only=True)["best_validation"]
    assert train.main(["--model_dir", str(model_dir), "--epochs", "3", "--max_batches", "1", "--num_workers", "0",
                       "--device", "cpu"]) == 0
    after = torch.load(model_dir / "train_state_epoch3.pth", weights_only=True)["best_validation"]
    assert after <= before
    assert len(list(model_dir.glob("net_epoch_bestval_at*.pth"))) == 1


def test_a_per_iteration_schedule_spans_the_steps_that_run(trained: dict[str, Path]) -> None:
    """--max_batches 2 on a 4-batch loader: the cosine decays over those 2 steps and ends at
    lr_min (it used to span the loader's 4 batches and stop halfway)."""
    hypes = load_hypes(trained["hypes"])
    hypes["optimizer"]["lr"] = 1e-3
    hypes["lr_scheduler"] = {"core_method": "cosineannealwarm", "epoches": 1, "warmup_lr": 1e-5,
                             "warmup_epoches": 0, "lr_min": 1e-5}
    save_hypes(hypes, trained["base"] / "cosine.yaml")
    model_dir = trained["base"] / "cosine"
    assert train.main(["--hypes_yaml", str(trained["base"] / "cosine.yaml"), "--out", str(model_dir), "--epochs", "1",
                       "--max_batches", "2", "--num_workers", "0", "--device", "cpu", "--no_validation"]) == 0
    logged = [value for _, value in read_scalars(model_dir)["lr"]]  # the rate after each step
    assert train.steps_per_epoch(4, 2) == 2 and train.steps_per_epoch(4, None) == 4
    assert logged == pytest.approx([1e-5 + 0.5 * (1e-3 - 1e-5), 1e-5])


def test_step_benchmark_times_both_models_on_the_same_batches(opv2v_root: Path) -> None:
    from revqom_plugin.experiments import benchmark_step

    report = benchmark_step.measure(opv2v_root, steps=2, k=4, device_name="cpu")
    assert report["steps"] == 2 and len(report["times"]["raw"]) == len(report["times"]["revqom"]) == 2
    assert report["raw_seconds"] > 0 and report["revqom_seconds"] > 0
    assert report["overhead"] == report["revqom_seconds"] / report["raw_seconds"] - 1
