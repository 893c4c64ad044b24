"""``revqom-codebook``: export, inspect and compare ReVQom codebook files.

    revqom-codebook export CHECKPOINT -o codebooks.safetensors [--prefix KEY_PREFIX]
                           [--tables none|ema|indices] [--indices maps.npy ...] [--context]
    revqom-codebook inspect codebooks.safetensors [--context_network network.safetensors] [--json]
    revqom-codebook diff a.safetensors b.safetensors [--atol 0] [--json]

``export`` reads a checkpoint state dict with ``torch.load(weights_only=True)`` (never
unpickling objects), takes ``<prefix>codebooks`` (a key ending in ``quantizer.codebooks``
is found automatically when there is exactly one), optionally fits entropy tables from
the quantizer's EMA counts (``--tables ema``) or from index maps saved with ``numpy.save``
(``--tables indices``, loaded with ``allow_pickle=False``), and writes a codebook file.
``inspect --context_network`` also checks a learned context network against the codebooks
and prints the fingerprint that messages of the set with it carry.

Exit status: 0 success (``diff``: identical), 1 ``diff`` found differences, 2 error.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Sequence

import numpy as np

from ..bitstream.codebook_file import load_codebooks, reserved_metadata_keys, save_codebooks
from ..bitstream.codebook_set import CodebookSet
from ..bitstream.context_network_file import with_context_network_file
from ..bitstream.errors import CodebookFileError, MessageError
from ..bitstream.tables import fit_tables
from ..errors import UsageError


class CliError(UsageError):
    """A bad argument or input file of ``revqom-codebook``: printed, exit status 2."""


# ----------------------------------------------------------------------- export
def _read_state_dict(path: str) -> dict[str, object]:
    import torch  # only export needs torch

    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # torch raises several types for corrupt or unsafe files
        raise CliError(f"cannot read checkpoint {path}: {error}") from error
    for wrapper in ("model", "state_dict"):
        if isinstance(state, dict) and isinstance(state.get(wrapper), dict):
            state = state[wrapper]
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise CliError(f"{path} does not hold a state dict of tensors")
    return {str(k).removeprefix("module."): v for k, v in state.items()}


def _find_prefix(state: dict[str, object], prefix: str | None) -> str:
    """The key prefix such that ``prefix + 'codebooks'`` is the codebook tensor."""
    if prefix is not None:
        for candidate in (prefix, prefix + ".", prefix + "quantizer.", prefix + ".quantizer."):
            if candidate + "codebooks" in state:
                return candidate
        raise CliError(f"no '{prefix}codebooks' (or '{prefix}quantizer.codebooks') in the checkpoint")
    found = sorted(k[: -len("codebooks")] for k in state if k == "codebooks" or k.endswith("quantizer.codebooks"))
    if len(found) != 1:
        listing = ", ".join(k + "codebooks" for k in found) or "none"
        raise CliError(f"give --prefix: codebook tensors in the checkpoint: {listing}")
    return found[0]


def _export(args: argparse.Namespace) -> int:
    state = _read_state_dict(args.checkpoint)
    prefix = _find_prefix(state, args.prefix)
    codebooks = state[prefix + "codebooks"].detach().cpu().float().numpy()  # type: ignore[union-attr]
    if codebooks.ndim != 3:
        raise CliError(f"{prefix}codebooks has shape {codebooks.shape}, expected [n_q, K, dim]")
    num_stages, size, _ = codebooks.shape
    tables = None
    if args.tables == "ema":
        if args.context:
            raise CliError("--context needs --tables indices (EMA counts have no spatial context)")
        key = prefix + "ema_counts"
        if key not in state:
            raise CliError(f"no '{key}' in the checkpoint for --tables ema")
        counts = state[key].detach().cpu().double().numpy()  # type: ignore[union-attr]
        tables = fit_tables(counts, size, num_stages, args.smoothing)
    elif args.tables == "indices":
        if not args.indices:
            raise CliError("--tables indices needs --indices FILE.npy ...")
        maps = []
        for path in args.indices:
            try:
                maps.append(np.load(path, allow_pickle=False))
            except (OSError, ValueError) as error:
                raise CliError(f"cannot read index maps {path}: {error}") from error
        try:
            tables = fit_tables(maps, size, num_stages, args.smoothing, context=args.context)
        except ValueError as error:
            raise CliError(str(error)) from error
    elif args.indices or args.context:
        raise CliError("--indices and --context need --tables indices")
    metadata = {"source": os.path.basename(args.checkpoint), "key": prefix + "codebooks"}
    if args.name:
        metadata["name"] = args.name
    for item in args.meta or []:
        key, sep, value = item.partition("=")
        if not sep or not key or key in reserved_metadata_keys():
            raise CliError(f"--meta wants KEY=VALUE with a free key, got {item!r}")
        metadata[key] = value
    code_set = CodebookSet(codebooks, tables)
    fingerprint = save_codebooks(args.output, code_set, metadata)
    print(f"wrote {args.output}: n_q={num_stages} K={size} dim={codebooks.shape[2]} "
          f"tables={'none' if tables is None else ('context' if tables.has_context else 'order-0')} "
          f"fingerprint={fingerprint.hex()}")
    return 0


# ---------------------------------------------------------------------- inspect
def describe(path: str, context_network: str | None = None) -> dict[str, object]:
    """What ``inspect`` prints, as a dict; with ``context_network`` (a context-network file
    fitted on these codebooks), its sizes and digest and the fingerprint of the set with it."""
    loaded = load_codebooks(path)
    norms = np.linalg.norm(loaded.codebooks, axis=2)
    info: dict[str, object] = {
        "file": str(path),
        "format_version": loaded.metadata.get("format_version"),
        "fingerprint": loaded.fingerprint.hex(),
        "num_stages": loaded.num_stages,
        "codebook_size": loaded.codebook_size,
        "dim": loaded.dim,
        "fixed_rate_bits_per_pixel": loaded.num_stages * int(np.log2(loaded.codebook_size)),
        "metadata": {k: v for k, v in loaded.metadata.items() if k not in reserved_metadata_keys()},
        "stages": [
            {"stage": s, "mean_norm": float(norms[s].mean()), "max_norm": float(norms[s].max()),
             "duplicate_codes": int(loaded.codebook_size - len(np.unique(loaded.codebooks[s], axis=0)))}
            for s in range(loaded.num_stages)
        ],
        "tables": None,
    }
    if loaded.tables is not None:
        rows = loaded.tables.summary()
        info["tables"] = {
            "precision": loaded.tables.precision,
            "context_model": loaded.tables.has_context,
            "context_rows": loaded.tables.num_context_rows,
            "order0_bits_per_pixel": float(sum(r["entropy_bits"] for r in rows)),
            "stages": rows,
        }
    info["context_network"] = None
    if context_network is not None:
        code_set = with_context_network_file(loaded.codebook_set, context_network)
        network = code_set.network
        assert network is not None
        info["context_network"] = {
            "file": str(context_network), "digest": network.digest.hex(), "num_stages": network.num_stages,
            "embed_dim": network.embed_dim, "hidden_dim": network.hidden_dim,
            "activation_bits": network.activation_bits, "message_fingerprint": code_set.fingerprint.hex(),
        }
    return info


def _inspect(args: argparse.Namespace) -> int:
    info = describe(args.file, args.context_network)
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    print(f"{info['file']}: format_version {info['format_version']}, fingerprint {info['fingerprint']}")
    print(f"  K={info['codebook_size']} n_q={info['num_stages']} dim={info['dim']} "
          f"fixed-rate {info['fixed_rate_bits_per_pixel']} bits/pixel")
    for key, value in info["metadata"].items():  # type: ignore[union-attr]
        print(f"  {key}: {value}")
    for row in info["stages"]:  # type: ignore[union-attr]
        print(f"  stage {row['stage']}: mean |e| {row['mean_norm']:.4g}, max |e| {row['max_norm']:.4g}, "
              f"duplicate codes {row['duplicate_codes']}")
    tables = info["tables"]
    if tables is None:
        print("  entropy tables: none")
    else:
        print(f"  entropy tables: precision {tables['precision']} bits, context model "
              f"{'yes' if tables['context_model'] else 'no'} ({tables['context_rows']} rows), "
              f"order-0 entropy {tables['order0_bits_per_pixel']:.3f} bits/pixel")
        for row in tables["stages"]:
            print(f"    stage {row['stage']}: {row['entropy_bits']:.3f} bits, top code {row['top_code']} "
                  f"p={row['top_code_probability']:.4f}, {row['context_rows']} context rows")
    network = info["context_network"]
    if network is not None:
        print(f"  context network {network['file']}: {network['num_stages']} stages, E={network['embed_dim']} "
              f"h={network['hidden_dim']}, digest {network['digest']}; messages carry {network['message_fingerprint']}")
    return 0


# ------------------------------------------------------------------------- diff
def compare(path_a: str, path_b: str, atol: float = 0.0) -> dict[str, object]:
    """What ``diff`` prints, as a dict (``identical`` is True when the fingerprints agree)."""
    a, b = load_codebooks(path_a), load_codebooks(path_b)
    result: dict[str, object] = {
        "a": str(path_a), "b": str(path_b),
        "fingerprint_a": a.fingerprint.hex(), "fingerprint_b": b.fingerprint.hex(),
        "identical": a.fingerprint == b.fingerprint,
        "shape_a": list(a.codebooks.shape), "shape_b": list(b.codebooks.shape),
        "stages": [],
    }
    if a.codebooks.shape != b.codebooks.shape:
        result["same_shape"] = False
    else:
        result["same_shape"] = True
        diff = np.abs(a.codebooks.astype(np.float64) - b.codebooks.astype(np.float64))
        exact = np.any(a.codebooks.view(np.uint32) != b.codebooks.view(np.uint32), axis=2)
        for stage in range(a.num_stages):
            per_code = diff[stage].max(axis=1)
            changed = np.flatnonzero((per_code > atol) | (exact[stage] & (atol == 0)))
            result["stages"].append({  # type: ignore[union-attr]
                "stage": stage, "codes_differing": len(changed), "codes": changed.tolist()[:32],
                "max_abs_diff": float(diff[stage].max()),
            })
        result["max_abs_diff"] = float(diff.max())
    if a.tables is None and b.tables is None:
        result["tables"] = "none"
    elif a.tables is None or b.tables is None:
        result["tables"] = "only in " + ("a" if b.tables is None else "b")
    elif a.tables.equals(b.tables):
        result["tables"] = "identical"
    else:
        detail = "different"
        if a.tables.freqs.shape == b.tables.freqs.shape:
            stages = np.flatnonzero(np.any(a.tables.freqs != b.tables.freqs, axis=1)).tolist()
            detail += f" (order-0 rows differ at stages {stages}; context rows {a.tables.num_context_rows} vs {b.tables.num_context_rows})"
        result["tables"] = detail
    return result


def _diff(args: argparse.Namespace) -> int:
    result = compare(args.a, args.b, args.atol)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(f"a: {result['a']} {result['fingerprint_a']} shape {tuple(result['shape_a'])}")
        print(f"b: {result['b']} {result['fingerprint_b']} shape {tuple(result['shape_b'])}")
        if not result["same_shape"]:
            print("  different shapes: codewords not compared")
        else:
            for row in result["stages"]:  # type: ignore[union-attr]
                codes = f" (codes {row['codes']}{'...' if row['codes_differing'] > len(row['codes']) else ''})" \
                    if row["codes_differing"] else ""
                print(f"  stage {row['stage']}: {row['codes_differing']} codes differ{codes}, "
                      f"max |diff| {row['max_abs_diff']:.6g}")
        print(f"  tables: {result['tables']}")
        print("  identical" if result["identical"] else "  fingerprints differ")
    return 0 if result["identical"] else 1


# ------------------------------------------------------------------------- main
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="revqom-codebook", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    export = sub.add_parser("export", help="write a codebook file from a codec checkpoint")
    export.add_argument("checkpoint", help="state dict saved with torch.save (read with weights_only=True)")
    export.add_argument("-o", "--output", required=True, help="codebook file to write (.safetensors)")
    export.add_argument("--prefix", help="state-dict key prefix of the quantizer (or of the codec)")
    export.add_argument("--tables", choices=("none", "ema", "indices"), default="none",
                        help="entropy tables: none, from the EMA counts, or fitted on --indices maps")
    export.add_argument("--indices", nargs="*", help=".npy index maps [N, n_q, H, W] or [n_q, H, W]")
    export.add_argument("--context", action="store_true", help="also fit the context model (--tables indices)")
    export.add_argument("--smoothing", type=float, default=0.5, help="additive pseudo-count per code")
    export.add_argument("--name", help="version name stored in the metadata (the registry uses it)")
    export.add_argument("--meta", nargs="*", help="extra KEY=VALUE metadata")
    export.set_defaults(run=_export)
    inspect = sub.add_parser("inspect", help="print K, n_q, dim, tables and the fingerprint of a codebook file")
    inspect.add_argument("file")
    inspect.add_argument("--context_network", metavar="FILE",
                         help="a learned context network fitted on these codebooks (checked against them)")
    inspect.add_argument("--json", action="store_true")
    inspect.set_defaults(run=_inspect)
    diff = sub.add_parser("diff", help="compare two codebook files")
    diff.add_argument("a")
    diff.add_argument("b")
    diff.add_argument("--atol", type=float, default=0.0, help="a code differs when some |diff| exceeds this")
    diff.add_argument("--json", action="store_true")
    diff.set_defaults(run=_diff)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(list(sys.argv[1:] if argv is None else argv))
    except SystemExit as exit_:  # argparse exits on --help and on usage errors
        return int(exit_.code or 0)
    try:
        return int(args.run(args))
    except (UsageError, CodebookFileError, MessageError, ValueError) as error:
        print(f"revqom-codebook {args.command}: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
