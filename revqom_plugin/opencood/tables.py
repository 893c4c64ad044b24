"""Entropy models for a model's codec slots: tables fitted on the training split's code
usage, and learned context networks attached from their files.

A deployment ships the tables with the codebooks; here they are learned from the codes
the trained model produces on training frames, never on the frames it is evaluated on.
A context network (``revqom-learned-coding`` fits one on training frames too) is read
from its file and attached to the slot whose codebooks it was fitted on.
"""

from __future__ import annotations

import copy
import os

import torch
from torch import nn
from torch.utils.data import DataLoader

from ..bitstream import (
    CodebookMismatchError,
    ContextNetwork,
    codebook_fingerprint,
    load_context_network,
    with_fitted_network,
)
from ..codec import PLAIN_LINK
from .batch import to_device
from .datasets import build_dataset
from .slots import codec_slots

#: the file name ``revqom-learned-coding`` gives a model's context network, in its model dir
CONTEXT_NETWORK_FILE = "context_network.safetensors"


def collect_codes(model: nn.Module, hypes: dict, split_dir: str, num_frames: int | None,
                  num_workers: int = 0, frame_seed: int = 0) -> list[list[torch.Tensor]]:
    """Per codec slot, the codes [N, n_q, H, W] (all N agents) of each of the first
    ``num_frames`` frames (None: all) of ``split_dir``.

    Runs ``model`` (eval mode, no grad, the plain link) over the split (test collate, batch
    1, no augmentation, each frame's point shuffle seeded by ``frame_seed`` and its index);
    the slots' links and frame counters are restored afterwards.
    """
    slots = codec_slots(model)
    if not slots:
        raise ValueError("the model has no ReVQom codec slot")
    split_hypes = copy.deepcopy(hypes)
    split_hypes["validate_dir"] = split_dir  # train=False reads validate_dir without augmentation
    dataset = build_dataset(split_hypes, visualize=False, train=False, frame_seed=frame_seed)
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
                if num_frames is not None and used >= num_frames:
                    break
                model(to_device(batch, device)["ego"])
                for store, slot in zip(codes, slots):
                    store.append(slot.last.indices.cpu())
    finally:
        for slot, (link, frames) in zip(slots, saved):
            slot.link, slot.frames = link, frames  # the evaluation's frame ids (loss seeds) start where they were
        model.train(was_training)
    return codes


def fit_tables_on_split(model: nn.Module, hypes: dict, num_frames: int, context: bool = False,
                        num_workers: int = 0, frame_seed: int = 0) -> int:
    """Fit and attach every codec slot's entropy tables on training-split code usage.

    The codes are those of the first ``num_frames`` frames of ``hypes["root_dir"]``
    (:func:`collect_codes`); each slot's ``wire`` fits its tables on them.

    Returns:
        frames used (fewer than ``num_frames`` when the split is shorter).
    """
    if num_frames < 1:
        raise ValueError(f"num_frames must be >= 1, got {num_frames}")
    if not codec_slots(model):
        raise ValueError("the model has no ReVQom codec slot to fit entropy tables for")
    codes = collect_codes(model, hypes, hypes["root_dir"], num_frames, num_workers, frame_seed)
    if not codes[0]:
        raise ValueError(f"no frames in the training split {hypes['root_dir']}")
    for slot, maps in zip(codec_slots(model), codes):
        slot.wire.fit_entropy_tables(maps, context=context)
    return len(codes[0])


def attach_context_network(model: nn.Module, path: str | os.PathLike) -> ContextNetwork:
    """Load the context-network file ``path`` once and attach it to every codec slot of
    ``model`` whose codebooks it was fitted on (their ``wire.context_network``); returns the
    network.

    Raises:
        CodebookFileError: not a valid context-network file.
        CodebookMismatchError: no slot has the codebooks the network was fitted on.
        ValueError: the model has no codec slot.
    """
    slots = codec_slots(model)
    if not slots:
        raise ValueError("the model has no ReVQom codec slot to attach a context network to")
    network, metadata = load_context_network(path)
    fitted_on = bytes.fromhex(metadata["codebook_fingerprint"])
    name = f"context network {os.fspath(path)}"
    own = [codebook_fingerprint(slot.wire.codebook_set().codebooks) for slot in slots]
    if fitted_on not in own:
        raise CodebookMismatchError(expected=own[0], received=fitted_on, what=name)
    for slot, fingerprint in zip(slots, own):
        if fingerprint == fitted_on:
            slot.wire.context_network = with_fitted_network(slot.wire.codebook_set(), network, fitted_on, name).network
    return network
