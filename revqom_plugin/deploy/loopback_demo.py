"""Loopback demo: ReVQom tile packets from a sender process to a receiver process over UDP.

Runs on 127.0.0.1 only, for a bounded number of frames, and stops by itself. Frames
come from a small codec fitted on synthetic BEV features (``--source codec``, needs
torch) or from synthetic code maps (``--source random``, numpy only); no dataset.

    revqom-loopback --frames 20 --loss 0.1 --max_bytes 3000
    revqom-loopback --source random --tile_size 16 --loss 0.3 --corrupt 0.05
    revqom-loopback --coding network --frames 10 --tile_size 0

``--coding network`` first fits a learned context model on the training maps (torch,
``--network_steps`` a stage); both processes load it from its own file.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict

import numpy as np

from ..bitstream import CodebookSet, fit_tables
from ..bitstream.tiles import CODINGS
from .loopback import format_report, run_loopback
from .synthetic_codes import blob_map


def synthetic_features(
    rng: np.random.Generator, count: int, channels: int, height: int, width: int, foreground: float = 0.03,
    blob: int = 4, kinds: int = 8, noise: float = 0.3,
) -> np.ndarray:
    """[count, C, H, W] BEV-like features: zero background, ~``foreground`` of the pixels
    in ``blob`` x ``blob`` objects at random grid cells, object ``i`` of kind ``i % kinds``
    (a fixed feature vector plus ``noise``). Every frame holds the same kinds of objects
    in other places, so the codec's per-frame GroupNorm statistics, and with them the
    background code, barely change from frame to frame."""
    vectors = np.random.default_rng(99).standard_normal((kinds, channels)).astype(np.float32) * 2.0
    cells_h, cells_w = height // blob, width // blob
    objects = max(1, int(round(foreground * height * width / blob**2)))
    out = np.zeros((count, channels, height, width), dtype=np.float32)
    for n in range(count):
        for i, cell in enumerate(rng.choice(cells_h * cells_w, size=objects, replace=False)):
            r, c = divmod(int(cell), cells_w)
            patch = vectors[i % kinds][:, None, None] + noise * rng.standard_normal((channels, blob, blob))
            out[n, :, r * blob : (r + 1) * blob, c * blob : (c + 1) * blob] = patch
    return out


def codec_frames(args: argparse.Namespace, rng: np.random.Generator) -> tuple[CodebookSet, np.ndarray, np.ndarray]:
    """(codebooks with tables, the training maps [8, n_q, H, W], the frames to send
    [F, n_q, H, W]) of a small codec fitted on synthetic features."""
    import torch

    from revqom_plugin.codec import CodecWire, ReVQomCodec

    torch.manual_seed(args.seed)
    codec = ReVQomCodec(channels=64, reduction=4, codebook_size=args.codebook_size, num_stages=args.stages)
    train = torch.from_numpy(synthetic_features(rng, 8, 64, args.height, args.width))
    codec.train()
    with torch.no_grad():
        for _ in range(10):  # k-means init, then EMA steps
            codec(train)
    codec.eval()
    wire = CodecWire(codec)
    train_maps = codec.encode(train)
    wire.fit_entropy_tables(train_maps, context=True)
    test = torch.from_numpy(synthetic_features(rng, args.frames, 64, args.height, args.width))
    return wire.codebook_set(), train_maps.numpy(), codec.encode(test).numpy()


def random_frames(args: argparse.Namespace, rng: np.random.Generator) -> tuple[CodebookSet, np.ndarray, np.ndarray]:
    """As :func:`codec_frames`, with synthetic code maps and random codebooks (numpy only)."""
    size, stages = args.codebook_size, args.stages
    make = lambda: blob_map(rng, size, stages, args.height, args.width)
    train_maps = np.stack([make() for _ in range(8)])
    tables = fit_tables(list(train_maps), size, stages, context=True)
    codebooks = rng.standard_normal((stages, size, 16)).astype(np.float32)
    return CodebookSet(codebooks, tables), train_maps, np.stack([make() for _ in range(args.frames)])


def with_fitted_network(code_set: CodebookSet, train_maps: np.ndarray, steps: int, seed: int) -> CodebookSet:
    """``code_set`` with a small learned context network fitted on ``train_maps`` (torch)."""
    from revqom_plugin.codec.context_network import train_context_network, to_integer_network

    model = train_context_network(train_maps, code_set.codebook_size, steps=steps, batch_size=4, embed_dim=8,
                                  hidden_dim=32, seed=seed, progress=sys.stderr.isatty())
    return code_set.with_network(to_integer_network(model))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=20)
    parser.add_argument("--loss", type=float, default=0.1, help="packet loss rate")
    parser.add_argument("--corrupt", type=float, default=0.0, help="rate of packets with a flipped bit")
    parser.add_argument("--max_bytes", type=int, default=None, help="byte budget per frame")
    parser.add_argument("--tile_size", type=int, default=32, help="0: one whole-map message per frame")
    parser.add_argument("--stages_per_packet", type=int, default=None)
    parser.add_argument("--bundle_bytes", type=int, default=None,
                        help="send the tiles in tile bundles (format version 3) of at most this many bytes")
    parser.add_argument("--coding", default="auto", choices=CODINGS)
    parser.add_argument("--network_steps", type=int, default=100,
                        help="with --coding network: training steps a stage of the context network")
    parser.add_argument("--source", default="codec", choices=("codec", "random"))
    parser.add_argument("--height", type=int, default=128)
    parser.add_argument("--width", type=int, default=128)
    parser.add_argument("--codebook_size", type=int, default=64)
    parser.add_argument("--stages", type=int, default=3)
    parser.add_argument("--interval", type=float, default=0.01, help="seconds between frames")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--deadline", type=float, default=30.0, help="the receiver stops after this many seconds")
    parser.add_argument("--json", help="also write the report here")
    args = parser.parse_args(argv)
    if not 1 <= args.frames <= 10_000:
        parser.error("--frames must be in 1..10000")
    if args.network_steps < 1:
        parser.error("--network_steps must be >= 1")
    rng = np.random.default_rng(args.seed)
    code_set, train_maps, frames = (codec_frames if args.source == "codec" else random_frames)(args, rng)
    if args.coding == "network":
        code_set = with_fitted_network(code_set, train_maps, args.network_steps, args.seed)
    report = run_loopback(
        code_set, frames, loss=args.loss, corrupt=args.corrupt, max_bytes=args.max_bytes,
        tile_size=args.tile_size or None, stages_per_packet=args.stages_per_packet, coding=args.coding,
        bundle_bytes=args.bundle_bytes, interval=args.interval, seed=args.seed, deadline_s=args.deadline,
    )
    print(format_report(report))
    if args.json:
        with open(args.json, "w") as handle:
            json.dump({"summary": report.summary(), "refusals": asdict(report.refusals),
                       "frames": [vars(f) for f in report.frames]}, handle, indent=2)
    return 0 if report.sender_ok and report.receiver_ok else 1


if __name__ == "__main__":
    sys.exit(main())
