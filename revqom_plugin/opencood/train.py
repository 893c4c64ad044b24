"""`revqom-train`: OpenCOOD training with the ReVQom codec (or any stock OpenCOOD model).

    revqom-train --hypes_yaml FILE [--out DIR] [--init_from BASELINE_DIR] [--epochs N]
    revqom-train --model_dir DIR            # resume
    torchrun --nproc_per_node 2 -m revqom_plugin.opencood.train --hypes_yaml FILE

Uses OpenCOOD's datasets, collate functions, loss, optimizer and scheduler. Writes
``config.yaml`` (with the resolved ``revqom`` block), ``net_epochN.pth`` (model state
dict, as OpenCOOD), ``train_state_epochN.pth`` (optimizer, scheduler, best validation
loss), ``net_epoch_bestval_atN.pth`` (the epoch with the lowest validation loss so far,
named as HEAL names it; ``revqom-infer --epoch best`` evaluates it) and tensorboard logs:
OpenCOOD's tags (``Regression_loss``, ``Confidence_loss``, ``Validate_Loss``), the codec's
loss terms, ``lr``, and the codec's health per stage (``Codec/...``, see
:mod:`revqom_plugin.opencood.health`) every ``--log_every`` steps.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import random
import statistics
import sys
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from torch.utils.data import DataLoader, DistributedSampler
from tqdm import tqdm

from .batch import autocast_context, gradient_scaler, resolve_device, to_device
from .builder import build_model, resolved_hypes
from ..cli import run_tool
from .checkpoint import (init_from_baseline, latest_checkpoint, load_strict, read_train_state, save_best_checkpoint,
                         save_checkpoint)
from .config import ReVQomSettings, revqom_settings
from .datasets import DatasetError, build_dataset
from .health import codec_health_scalars
from .hypes import load_hypes, save_hypes
from .loss import ReVQomLoss
from .run_dir import RunDirectory, atomic_write
from .shims import require_opencood
from .slots import codec_slots, network_parameters
from .stack import create_opencood_loss, setup_lr_scheduler


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--hypes_yaml", help="OpenCOOD hypes file (with `compression: revqom` or not)")
    parser.add_argument("--model_dir", default="", help="resume training in this model dir")
    parser.add_argument("--out", default="", help="output dir (default logs/<name>_<timestamp>)")
    parser.add_argument("--init_from", default="",
                        help="initialise from a trained model dir or .pth (raw, or a codec run: its codec tensors load too)")
    parser.add_argument("--epochs", type=int, help="override train_params.epoches")
    parser.add_argument("--max_batches", type=int, help="stop each epoch after this many batches (smoke runs)")
    parser.add_argument("--num_workers", type=int, default=2, help="DataLoader workers")
    parser.add_argument("--device", default="", help="cpu, cuda or cuda:N (default: cuda:0 when available, else cpu)")
    parser.add_argument("--half", action="store_true",
                        help="mixed precision: float16 autocast with loss scaling on CUDA (as OpenCOOD's --half), "
                             "bfloat16 autocast on the CPU; the quantizer stays in float32")
    parser.add_argument("--log_every", type=int, default=10,
                        help="steps between the codec health scalars in tensorboard (default 10)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no_validation", action="store_true", help="skip the validation loss")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace an earlier run in --out (its checkpoints are removed first)")
    parser.add_argument("--reset_optimizer", action="store_true",
                        help="resume the model from --model_dir with a fresh optimizer and scheduler "
                             "(when its train_state file is missing or broken)")
    args = parser.parse_args(argv)
    if not args.hypes_yaml and not args.model_dir:
        parser.error("give --hypes_yaml FILE or --model_dir DIR")
    if args.max_batches is not None and args.max_batches < 1:
        parser.error(f"--max_batches must be >= 1, got {args.max_batches}")
    if args.epochs is not None and args.epochs < 1:
        parser.error(f"--epochs must be >= 1, got {args.epochs}")
    if args.log_every < 1:
        parser.error(f"--log_every must be >= 1, got {args.log_every}")
    return args


@dataclass
class Run:
    """One training run: where it writes, who this process is, and what it trains."""

    out_dir: Path
    rank: int
    world_size: int
    device: torch.device
    model: torch.nn.Module
    criterion: ReVQomLoss
    optimizer: torch.optim.Optimizer
    scheduler: Any
    train_loader: DataLoader
    val_loader: DataLoader
    sampler: DistributedSampler | None
    start_epoch: int
    train_params: dict[str, Any]
    half: bool = False
    scaler: torch.amp.GradScaler | None = None
    best_validation: float = float("inf")
    #: the codec warm-up (``codec_warmup_steps``): steps before this global step do not update
    #: ``held`` (every parameter outside the codecs)
    held_steps: int = 0
    held: list[torch.nn.Parameter] = field(default_factory=list)

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def _distributed_setup(device_name: str) -> tuple[int, int, torch.device]:
    """(rank, world size, device); initialises the process group under torchrun (where
    each CUDA process takes the device of its ``LOCAL_RANK``)."""
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    device = resolve_device(device_name)
    if world_size > 1:
        local_rank = int(os.environ.get("LOCAL_RANK", "0"))
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
        if device.type == "cuda":
            device = resolve_device(f"cuda:{local_rank}")
            torch.cuda.set_device(device)
        return dist.get_rank(), world_size, device
    if device.type == "cuda":
        torch.cuda.set_device(device)
    return 0, 1, device


def _output_dir(args: argparse.Namespace, hypes: dict) -> Path:
    if args.model_dir:
        return Path(args.model_dir)
    if args.out:
        return Path(args.out)
    stamp = datetime.now().strftime("%Y_%m_%d_%H_%M_%S")
    return Path("logs") / f"{hypes.get('name', 'model')}_{stamp}"


def _loaders(hypes: dict, args: argparse.Namespace, world_size: int) -> tuple[DataLoader, DataLoader,
                                                                               DistributedSampler | None]:
    """Training and validation loaders (OpenCOOD's datasets and collate functions)."""
    train_set = build_dataset(hypes, visualize=False, train=True)
    val_set = build_dataset(hypes, visualize=False, train=False)
    sampler = DistributedSampler(train_set, shuffle=True, seed=args.seed) if world_size > 1 else None
    batch_size = hypes["train_params"]["batch_size"]
    train_loader = DataLoader(
        train_set, batch_size=batch_size, shuffle=sampler is None, sampler=sampler,
        num_workers=args.num_workers, collate_fn=train_set.collate_batch_train, drop_last=True,
    )
    val_loader = DataLoader(
        val_set, batch_size=batch_size, shuffle=False, num_workers=args.num_workers,
        collate_fn=train_set.collate_batch_train, drop_last=False,
    )
    if len(train_loader) == 0:
        raise DatasetError(f"the training set {hypes['root_dir']} has fewer samples ({len(train_set)}) than one "
                           f"batch ({batch_size}): lower train_params.batch_size or add frames")
    return train_loader, val_loader, sampler


def read_run_hypes(args: argparse.Namespace) -> tuple[dict, ReVQomSettings | None]:
    """The hypes of the run (the resumed folder's config.yaml, else --hypes_yaml), parsed once."""
    hypes = load_hypes(Path(args.model_dir) / "config.yaml" if args.model_dir else Path(args.hypes_yaml))
    settings = revqom_settings(hypes)  # fails before any data is loaded on a bad revqom block
    if args.epochs is not None:
        hypes["train_params"]["epoches"] = args.epochs
    return hypes, settings


def build_trainable(hypes: dict, settings: ReVQomSettings | None, device: torch.device) -> tuple[torch.nn.Module,
                                                                                            ReVQomLoss]:
    """The hypes' model on ``device`` and its loss: OpenCOOD's detection loss plus the codec's terms."""
    return build_model(hypes, settings).to(device), ReVQomLoss(create_opencood_loss(hypes))


def prepare_run(args: argparse.Namespace, hypes: dict, settings: ReVQomSettings | None, out_dir: Path,
                rank: int, world_size: int, device: torch.device) -> Run:
    """Build data, model, loss, optimizer and scheduler; resume or initialise."""
    from opencood.tools import train_utils

    torch.manual_seed(args.seed)  # also fixes the DataLoader workers' numpy seeds
    np.random.seed(args.seed)  # OpenCOOD's shuffles and augmentation in this process (num_workers=0)
    random.seed(args.seed)
    train_loader, val_loader, sampler = _loaders(hypes, args, world_size)
    model, criterion = build_trainable(hypes, settings, device)
    start_epoch, best_validation = 0, float("inf")
    latest = latest_checkpoint(args.model_dir) if args.model_dir else None
    if latest is not None:
        path, start_epoch = latest
        load_strict(model, path)
        print(f"resuming from {path} (epoch {start_epoch})")
    elif args.init_from:
        report = init_from_baseline(model, args.init_from)
        if rank == 0:
            print(report.summary())
    optimizer = train_utils.setup_optimizer(hypes, model)
    scheduler = setup_lr_scheduler(hypes, optimizer, steps_per_epoch(len(train_loader), args.max_batches))
    if start_epoch:
        state = read_train_state(out_dir, start_epoch, reset=args.reset_optimizer)
        if state is not None:
            optimizer.load_state_dict(state["optimizer"])
            scheduler.load_state_dict(state["scheduler"])
            best_validation = float(state.get("best_validation", best_validation))
    if world_size > 1:
        model = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None,
            broadcast_buffers=False, find_unused_parameters=True,
        )
    if rank == 0 and not args.model_dir:
        atomic_write(out_dir / "config.yaml", lambda path: save_hypes(resolved_hypes(hypes, settings), path))
    held_steps = settings.codec_warmup_steps if settings else 0
    held = network_parameters(model) if held_steps else []
    return Run(out_dir, rank, world_size, device, model, criterion, optimizer, scheduler, train_loader, val_loader,
               sampler, start_epoch, hypes["train_params"], half=args.half,
               scaler=gradient_scaler(device, args.half), best_validation=best_validation,
               held_steps=held_steps, held=held)


def steps_per_epoch(loader_batches: int, max_batches: int | None) -> int:
    """Optimizer steps one epoch runs: the loader's batches, or ``--max_batches`` when fewer.
    A per-iteration schedule (``cosineannealwarm``) spans these, so that it decays over the
    steps that really run and not over the loader's length."""
    return loader_batches if max_batches is None else min(max_batches, loader_batches)


def train_epoch(run: Run, epoch: int, max_batches: int | None, writer: Any, log_every: int = 10) -> None:
    """One pass over the training loader (at most ``max_batches`` steps), logging every step
    (losses, ``lr``) and the codec's health every ``log_every`` steps."""
    if run.sampler is not None:
        run.sampler.set_epoch(epoch)
    run.model.train()
    autocast = autocast_context(run.device, run.half)
    batches = steps_per_epoch(len(run.train_loader), max_batches)
    progress = tqdm(run.train_loader, total=batches, desc=f"epoch {epoch}", disable=not run.is_main, leave=False)
    for i, batch in enumerate(progress):
        if i >= batches:
            break
        batch = to_device(batch, run.device)
        step = epoch * batches + i
        run.optimizer.zero_grad()
        with autocast():
            loss = run.criterion(run.model(batch["ego"]), batch["ego"]["label_dict"])
        (loss if run.scaler is None else run.scaler.scale(loss)).backward()
        if step < run.held_steps:
            for parameter in run.held:
                parameter.grad = None  # the optimizer skips a parameter without a gradient
        if run.scaler is None:
            run.optimizer.step()
        else:
            run.scaler.step(run.optimizer)
            run.scaler.update()
        if hasattr(run.scheduler, "step_update"):  # per-iteration schedules (cosineannealwarm)
            run.scheduler.step_update(step + 1)
        if run.is_main:
            run.criterion.logging(epoch, i, batches, writer, pbar=progress)
            if writer is not None:
                writer.add_scalar("lr", run.optimizer.param_groups[0]["lr"], step)
                if i % log_every == 0:
                    for tag, value in codec_health_scalars(run.model).items():
                        writer.add_scalar(tag, value, step)
    progress.close()


def main(argv: list[str] | None = None) -> int:
    """``revqom-train`` (see the module docstring); user errors end in one line (exit 2)."""
    return run_tool("revqom-train", train_main, argv)


def train_main(argv: list[str]) -> int:
    args = parse_args(argv)
    require_opencood()
    rank, world_size, device = _distributed_setup(args.device)
    hypes, settings = read_run_hypes(args)
    out_dir = _output_dir(args, hypes)
    claim = RunDirectory(out_dir, resume=bool(args.model_dir), overwrite=args.overwrite) if rank == 0 \
        else contextlib.nullcontext()
    with claim:
        run = prepare_run(args, hypes, settings, out_dir, rank, world_size, device)
        train_epochs(run, args)
    if run.world_size > 1:
        dist.destroy_process_group()
    if run.is_main:
        print(f"training finished; checkpoints in {run.out_dir}")
    return 0


def train_epochs(run: Run, args: argparse.Namespace) -> None:
    """Every epoch from ``run.start_epoch``: train, validate, step the schedule, save."""
    from tensorboardX import SummaryWriter

    writer = SummaryWriter(str(run.out_dir)) if run.is_main else None
    epochs = run.train_params["epoches"]
    eval_freq = run.train_params.get("eval_freq", 1)
    save_freq = run.train_params.get("save_freq", 1)
    try:
        for epoch in range(run.start_epoch, max(epochs, run.start_epoch)):
            train_epoch(run, epoch, args.max_batches, writer, args.log_every)
            improved = False
            if run.is_main and not args.no_validation and epoch % eval_freq == 0:
                val_loss = _validation_loss(run, args.max_batches)
                print(f"epoch {epoch}: validation loss {val_loss:.4f}")
                writer.add_scalar("Validate_Loss", val_loss, epoch)
                improved = val_loss < run.best_validation
                run.best_validation = min(run.best_validation, val_loss)
            if hasattr(run.scheduler, "step_update"):
                run.scheduler.step(epoch + 1)
            else:
                run.scheduler.step()
            if run.is_main and ((epoch + 1) % save_freq == 0 or epoch + 1 == epochs):
                save_checkpoint(run.model, run.optimizer, run.scheduler, run.out_dir, epoch + 1,
                                best_validation=run.best_validation)
            if run.is_main and improved:
                save_best_checkpoint(run.model, run.out_dir, epoch + 1)
    finally:
        if writer is not None:
            writer.close()
    _check_codebooks_in_sync(run)


def _check_codebooks_in_sync(run: Run) -> None:
    """Write every rank's codebook fingerprints to ``codebook_fingerprints.json``; differing ranks are an error."""
    fingerprints = [slot.wire.fingerprint().hex() for slot in codec_slots(run.model)]
    gathered = [fingerprints]
    if run.world_size > 1:
        gathered = [None] * run.world_size
        dist.all_gather_object(gathered, fingerprints)
    if run.is_main:
        (run.out_dir / "codebook_fingerprints.json").write_text(
            json.dumps({f"rank{r}": fps for r, fps in enumerate(gathered)}, indent=2)
        )
    if any(fps != gathered[0] for fps in gathered):
        raise RuntimeError(f"codebooks differ between ranks: {gathered}")


@torch.no_grad()
def _validation_loss(run: Run, max_batches: int | None) -> float:
    """Mean loss (task + codec terms) over the validation loader, with a progress bar."""
    run.model.eval()
    autocast = autocast_context(run.device, run.half)
    batches = len(run.val_loader) if max_batches is None else min(max_batches, len(run.val_loader))
    losses = []
    for i, batch in enumerate(tqdm(run.val_loader, total=batches, desc="validation", leave=False)):
        if i >= batches:
            break
        batch = to_device(batch, run.device)
        with autocast():
            losses.append(float(run.criterion(run.model(batch["ego"]), batch["ego"]["label_dict"])))
    return statistics.mean(losses) if losses else float("nan")


if __name__ == "__main__":
    sys.exit(main())
