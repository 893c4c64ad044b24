"""Training runs of the experiments: shipped hypes pointed at a data folder, and
``revqom-train`` runs that resume (or are skipped) when their checkpoint is there."""

from __future__ import annotations

from pathlib import Path

from ..opencood.hypes import load_hypes, save_hypes
from ..shipped_hypes import shipped_hypes_file


def prepare_hypes(stem: str, data: Path, out: Path, name: str | None = None) -> tuple[Path, int]:
    """Copy the shipped ``hypes_yaml/synthetic/<stem>.yaml`` pointed at ``data`` (its
    ``train`` and ``validate`` splits) into ``out/<name or stem>.yaml``; returns the path and
    its epochs."""
    hypes = load_hypes(shipped_hypes_file(f"synthetic/{stem}.yaml"))
    hypes["root_dir"] = str(data / "train")
    hypes["validate_dir"] = str(data / "validate")
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{name or stem}.yaml"
    save_hypes(hypes, path)
    return path, int(hypes["train_params"]["epoches"])


def train_model(hypes_path: Path, model_dir: Path, epochs: int, device: str, init_from: Path | None,
                num_workers: int = 0, validate: bool = True, max_batches: int | None = None,
                seed: int = 0, tag: str = "") -> bool:
    """``revqom-train`` unless ``net_epoch<epochs>.pth`` exists (resuming a partial run);
    True when it trained.

    Args:
        validate: compute the validation loss after each epoch (and keep the best model).
        max_batches: at most this many steps per epoch.
        seed: ``revqom-train --seed`` (data order, augmentation, initialisation).
        tag: prefix of the progress lines (``[zoo]``, ``[demo]`` ...).
    """
    from ..opencood import train

    if (model_dir / f"net_epoch{epochs}.pth").is_file():
        print(f"{tag} {model_dir.name}: net_epoch{epochs}.pth exists, not trained again".strip())
        return False
    common = ["--epochs", str(epochs), "--num_workers", str(num_workers), "--device", device, "--seed", str(seed)]
    if max_batches is not None:
        common += ["--max_batches", str(max_batches)]
    if not validate:
        common.append("--no_validation")
    if list(model_dir.glob("net_epoch*.pth")):
        argv = ["--model_dir", str(model_dir), *common]  # resume a partial run
    else:
        argv = ["--hypes_yaml", str(hypes_path), "--out", str(model_dir), *common]
        if init_from is not None:
            argv += ["--init_from", str(init_from)]
    print(f"{tag} training {model_dir.name}: revqom-train {' '.join(argv)}".strip())
    train.train_main(argv)
    if not (model_dir / f"net_epoch{epochs}.pth").is_file():
        raise RuntimeError(f"training {model_dir} wrote no net_epoch{epochs}.pth")
    return True
