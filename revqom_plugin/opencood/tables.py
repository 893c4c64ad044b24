"""Entropy tables for a model's codec slots, fitted on the training split's code usage.

A deployment ships the tables with the codebooks; here they are learned from the codes
the trained model produces on training frames, never on the frames it is evaluated on.
"""

from __future__ import annotations

import copy

import torch
from torch import nn
from torch.utils.data import DataLoader

from ..codec import PLAIN_LINK
from .batch import to_device
from .datasets import build_dataset
from .slots import codec_slots


def fit_tables_on_split(model: nn.Module, hypes: dict, num_frames: int, context: bool = False,
                        num_workers: int = 0, frame_seed: int = 0) -> int:
    """Fit and attach every codec slot's entropy tables on training-split code usage.

    Runs ``model`` (eval mode, no grad, the plain link) over the first ``num_frames``
    frames of ``hypes["root_dir"]`` (test collate, batch 1, no augmentation, each frame's
    point shuffle seeded by ``frame_seed`` and its index; the slots' links and frame
    counters are restored afterwards), collects each slot's codes of
    all agents ([N, n_q, H, W] per frame) and fits ``slot.wire``'s tables on them.

    Returns:
        frames used (fewer than ``num_frames`` when the split is shorter).
    """
    slots = codec_slots(model)
    if not slots:
        raise ValueError("the model has no ReVQom codec slot to fit entropy tables for")
    if num_frames < 1:
        raise ValueError(f"num_frames must be >= 1, got {num_frames}")
    train_hypes = copy.deepcopy(hypes)
    train_hypes["validate_dir"] = hypes["root_dir"]  # train=False reads validate_dir without augmentation
    dataset = build_dataset(train_hypes, visualize=False, train=False, frame_seed=frame_seed)
    loader = DataLoader(dataset, batch_size=1, shuffle=False, num_workers=num_workers,
                        collate_fn=dataset.collate_batch_test)
    device = next(model.parameters()).device
    saved = [(slot.link, slot.frames) for slot in slots]
    codes: list[list[torch.Tensor]] = [[] for _ in slots]
    was_training = model.training
    model.eval()
    try:
        for slot in slots:
            slot.link = PLAIN_LINK
        with torch.no_grad():
            for used, batch in enumerate(loader):
                if used >= num_frames:
                    break
                model(to_device(batch, device)["ego"])
                for store, slot in zip(codes, slots):
                    store.append(slot.last.indices.cpu())
    finally:
        for slot, (link, frames) in zip(slots, saved):
            slot.link, slot.frames = link, frames  # the evaluation's frame ids (loss seeds) start where they were
        model.train(was_training)
    if not codes[0]:
        raise ValueError(f"no frames in the training split {hypes['root_dir']}")
    for slot, maps in zip(slots, codes):
        slot.wire.fit_entropy_tables(maps, context=context)
    return len(codes[0])
