"""Measure the learned context model on a trained model's codes (``revqom-learned-coding``).

For one model dir (a ReVQom model with one codec slot):

1. collect its codes on the first ``--train_frames`` frames of the training split (every
   agent's map) and on the whole test split;
2. train a :class:`~revqom_plugin.codec.context_network.ContextNetworkModel` on the
   training codes and round it to its integer network, saved as
   ``context_network.safetensors`` next to the checkpoint (reused on a later run unless
   ``--retrain``, so an interrupted measurement resumes);
3. code every collaborator's test map with it (real ANS bytes, decoded again and compared
   symbol for symbol), and with the shipped codings fitted on the first ``--table_frames``
   training frames (fixed rate, order-0 tables, context tables) and context tables fitted
   on the network's own training frames (:data:`CODINGS`);
4. write ``learned_coding.json`` (per coding: bits per pixel and bytes per map with a 95 %
   bootstrap interval over test frames, per-stage bits, coder times) and print a table.

Bytes per map count a version-2 message's header and CRC (54 bytes) on top of each
payload, as the zoo's entropy-coded evaluations do: for the learned coding, the size of a
network-coded version-2 message.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from ..bitstream import (
    OVERHEAD_BYTES_V2,
    bits_for_codebook_size,
    codebook_fingerprint,
    decode_indices_network,
    encode_indices_network,
    fit_tables,
    load_context_network,
    packed_size,
    save_context_network,
)
from ..bitstream.entropy import encode_indices
from ..codec.context_network import DEFAULT_ABOVE_WINDOW, train_context_network, to_integer_network
from ..errors import UserError
from ..opencood.inference import load_trained_model
from ..opencood.slots import codec_slots
from ..opencood.tables import CONTEXT_NETWORK_FILE, collect_codes

RESULT_FILE = "learned_coding.json"  # the zoo publishes both (zoo.LEARNED_CODING_FILES)
BOOTSTRAP_RESAMPLES = 1000


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="revqom-learned-coding", description=__doc__.split("\n\n")[0])
    parser.add_argument("model_dir", help="a trained ReVQom model dir (config.yaml and a checkpoint)")
    parser.add_argument("--data", default=None,
                        help="dataset root with train/ and test/ (default: the config's root_dir and validate_dir)")
    parser.add_argument("--train_frames", type=int, default=800, help="training frames whose codes train the network")
    parser.add_argument("--table_frames", type=int, default=40,
                        help="training frames the order-0 and context tables are fitted on (the zoo's 40)")
    parser.add_argument("--steps", type=int, default=900, help="training steps per stage")
    parser.add_argument("--embed_dim", type=int, default=16)
    parser.add_argument("--hidden_dim", type=int, default=64)
    parser.add_argument("--above_window", type=int, nargs=2, default=list(DEFAULT_ABOVE_WINDOW), metavar=("ROWS", "COLUMNS"),
                        help="rows above a pixel and (odd) columns around it that its stage's codes are read from")
    parser.add_argument("--seed", type=int, default=0, help="seed of the network's initialisation and batches")
    parser.add_argument("--max_test_frames", type=int, default=None, help="test frames to code (default: all)")
    parser.add_argument("--retrain", action="store_true", help=f"train again even if {CONTEXT_NETWORK_FILE} exists")
    parser.add_argument("--num_workers", type=int, default=1)
    return parser.parse_args(argv)


def measure(args: argparse.Namespace) -> dict[str, Any]:
    """Steps 1-4 of the module docstring; returns the summary written to ``learned_coding.json``."""
    model_dir = Path(args.model_dir)
    test_dir = str(Path(args.data) / "test") if args.data else None
    hypes, settings, model = load_trained_model(model_dir, test_dir)
    if args.data:
        hypes["root_dir"] = str(Path(args.data) / "train")
    slots = codec_slots(model)
    if settings is None or len(slots) != 1:
        raise UserError(f"{model_dir}: the learned coding is measured on ReVQom models with one codec slot")
    slot = slots[0]
    size, stages = slot.wire.codec.quantizer.codebook_size, slot.wire.codec.quantizer.num_stages
    fingerprint = codebook_fingerprint(slot.wire.codec.quantizer.codebooks.detach().cpu().numpy())
    frames = max(args.train_frames, args.table_frames)
    train_codes = collect_codes(model, hypes, hypes["root_dir"], frames, args.num_workers)[0]
    test_codes = collect_codes(model, hypes, hypes["validate_dir"], args.max_test_frames, args.num_workers)[0]
    network, training = _network(model_dir / CONTEXT_NETWORK_FILE, train_codes[: args.train_frames], size, fingerprint, args)
    table_maps = [maps.numpy() for maps in train_codes[: args.table_frames]]
    order0 = fit_tables(table_maps, size, stages)
    context = fit_tables(table_maps, size, stages, context=True)
    matched = fit_tables([maps.numpy() for maps in train_codes[: args.train_frames]], size, stages, context=True)
    codings = (*CODINGS, *(f"network_stages{prefix}" for prefix in range(1, stages)))
    bits: dict[str, list[float]] = {name: [] for name in codings}
    stage_bits = np.zeros(stages)
    pixels_per_map, seconds = 0, {"encode": 0.0, "decode": 0.0}
    maps_coded = 0
    for frame in tqdm(test_codes, desc="coding test frames", disable=not sys.stderr.isatty()):
        frame_bits = dict.fromkeys(codings, 0.0)
        for indices in frame[1:].numpy():  # the collaborators' maps: agent 0 is the ego
            pixels_per_map = indices[0].size
            frame_bits["fixed"] += 8.0 * (packed_size(indices.size, bits_for_codebook_size(size)) + OVERHEAD_BYTES_V2)
            frame_bits["order0"] += 8.0 * (len(encode_indices(indices, order0)) + OVERHEAD_BYTES_V2)
            frame_bits["context"] += 8.0 * (len(encode_indices(indices, context, context=True)) + OVERHEAD_BYTES_V2)
            frame_bits["context_matched"] += 8.0 * (len(encode_indices(indices, matched, context=True)) + OVERHEAD_BYTES_V2)
            start = time.perf_counter()
            payload = encode_indices_network(indices, network)
            seconds["encode"] += time.perf_counter() - start
            start = time.perf_counter()
            decoded = decode_indices_network(payload, network, stages, *indices.shape[1:])
            seconds["decode"] += time.perf_counter() - start
            if not np.array_equal(decoded, indices):
                raise RuntimeError("the learned coding did not decode to the codes it coded")
            frame_bits["network"] += 8.0 * (len(payload) + OVERHEAD_BYTES_V2)
            for prefix in range(1, stages):
                frame_bits[f"network_stages{prefix}"] += 8.0 * (
                    len(encode_indices_network(indices[:prefix], network)) + OVERHEAD_BYTES_V2)
            stage_bits += network.code_length_bits(indices)
            maps_coded += 1
        for name in codings:
            bits[name].append(frame_bits[name] / max(1, len(frame) - 1))
    if not maps_coded:
        raise UserError(f"{hypes['validate_dir']}: no collaborator maps to code")
    rates = {name: _rate(values, pixels_per_map) for name, values in bits.items()}
    summary = {
        "model_dir": str(model_dir), "test_dir": hypes["validate_dir"], "codebook_size": size, "num_stages": stages,
        "test_frames": len(test_codes), "maps_coded": maps_coded, "pixels_per_map": pixels_per_map,
        "train_frames": min(args.train_frames, len(train_codes)), "table_frames": len(table_maps),
        "network": {**training, "embed_dim": network.embed_dim, "hidden_dim": network.hidden_dim,
                    "above_window": list(network.above_window),
                    "activation_bits": network.activation_bits, "file": CONTEXT_NETWORK_FILE,
                    "ideal_bits_per_pixel_per_stage": (stage_bits / maps_coded / pixels_per_map).tolist()},
        "rates": rates,
        "encode_ms_per_map": 1e3 * seconds["encode"] / maps_coded,
        "decode_ms_per_map": 1e3 * seconds["decode"] / maps_coded,
        "context_table_rows": context.num_context_rows, "context_matched_table_rows": matched.num_context_rows,
        "lossless": True,
    }
    (model_dir / RESULT_FILE).write_text(json.dumps(summary, indent=1) + "\n")
    return summary


def made_by_the_default_recipe(summary: dict[str, Any]) -> bool:
    """Whether a ``learned_coding.json`` summary's network was trained with this tool's
    default options (training frames, steps, seed, widths and window; the window was 2 x 5
    before the summaries recorded it)."""
    defaults, network = parse_args(["model_dir"]), summary.get("network", {})
    made = (summary.get("train_frames"), network.get("steps_per_stage"), network.get("seed"), network.get("embed_dim"),
            network.get("hidden_dim"), network.get("above_window", [2, 5]))
    return made == (defaults.train_frames, defaults.steps, defaults.seed, defaults.embed_dim, defaults.hidden_dim,
                    defaults.above_window)


#: The codings measured on every map, by name: the fixed rate, order-0 and context tables
#: fitted on ``--table_frames`` frames, context tables fitted on the network's
#: ``--train_frames`` (``context_matched``), the learned context model; ``network_stages<k>``
#: (the first k stages only, learned coding) are added for k = 1..n_q - 1.
CODINGS = ("fixed", "order0", "context", "context_matched", "network")


def _network(path: Path, codes: list[torch.Tensor], size: int, fingerprint: bytes,
             args: argparse.Namespace) -> tuple[Any, dict[str, Any]]:
    """The integer network in ``path`` (trained there first when missing or ``--retrain``),
    and how it was trained."""
    if path.exists() and not args.retrain:
        network, metadata = load_context_network(path, fingerprint)
        return network, json.loads(metadata.get("training", "{}"))
    maps = torch.cat(codes)
    start = time.perf_counter()
    model = train_context_network(maps, size, steps=args.steps, embed_dim=args.embed_dim,
                                  hidden_dim=args.hidden_dim, above_window=tuple(args.above_window), seed=args.seed,
                                  progress=sys.stderr.isatty())
    training = {"train_maps": int(maps.shape[0]), "steps_per_stage": args.steps, "seed": args.seed,
                "train_seconds": time.perf_counter() - start}
    network = to_integer_network(model)
    save_context_network(path, network, fingerprint, {"training": json.dumps(training)})
    return network, training


def _rate(bits_per_frame: list[float], pixels: int) -> dict[str, Any]:
    """Mean bytes per map and bits per pixel with 95 % bootstrap intervals over test frames."""
    values = np.asarray(bits_per_frame)
    draws = np.random.default_rng(0).integers(0, len(values), (BOOTSTRAP_RESAMPLES, len(values)))
    means = values[draws].mean(axis=1)
    low, high = np.percentile(means, [2.5, 97.5])
    return {"bytes_per_map": values.mean() / 8.0, "bits_per_pixel": values.mean() / pixels,
            "bits_per_pixel_interval": [low / pixels, high / pixels]}


def format_table(summary: dict[str, Any]) -> str:
    """A markdown table of the summary's rates."""
    lines = ["| coding | bytes per map | bits per pixel [95 % interval] |", "|---|---:|---|"]
    for name, rate in summary["rates"].items():
        low, high = rate["bits_per_pixel_interval"]
        lines.append(f"| {name} | {rate['bytes_per_map']:.0f} | {rate['bits_per_pixel']:.2f} [{low:.2f}, {high:.2f}] |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        summary = measure(args)
    except UserError as error:
        print(f"revqom-learned-coding: {error}", file=sys.stderr)
        return 2
    print(format_table(summary))
    print(f"encode {summary['encode_ms_per_map']:.0f} ms, decode {summary['decode_ms_per_map']:.0f} ms per map; "
          f"written to {Path(args.model_dir) / RESULT_FILE}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
