"""``revqom-make-data``: write the synthetic OPV2V-format (or DAIR-V2X-C-format) dataset.

    python -m revqom_plugin.sim.cli --preset small --out data/synthetic_opv2v
    python -m revqom_plugin.sim.cli --preset small --layout dair --out data/synthetic_dair

Skips the work when ``<out>/data_protocol.yaml`` already records the same generator
version and parameters, layout included (``--force`` regenerates).
"""

from __future__ import annotations

import argparse
import os
import sys
from typing import Sequence

from ..cli import run_tool
from ..errors import UsageError, require
from .presets import LAYOUTS, PRESETS, make_preset

#: default ``--out`` per layout
DEFAULT_OUT = {"opv2v": "data/synthetic_opv2v", "dair": "data/synthetic_dair"}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="revqom-make-data", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--preset", choices=PRESETS, default="small",
                   help="ci: 3/2/2 frames in seconds; small: 200/50/50 frames; full: 2000/500/500; zoo: "
                        "2000/150/300 frames of 3 agents each (the model zoo's benchmark)")
    p.add_argument("--layout", choices=LAYOUTS, default="opv2v",
                   help="opv2v: <split>/<scenario>/<agent>/<timestamp>.{pcd,yaml} for OpenCOOD; dair: the "
                        "DAIR-V2X-C cooperative layout (ego vehicle + RSU only) for IntermediateFusionDatasetDAIR")
    p.add_argument("--out", help="dataset root (default: data/synthetic_opv2v, or data/synthetic_dair "
                                 "with --layout dair)")
    p.add_argument("--seed", type=int, default=0, help="base seed (splits and scenarios derive theirs)")
    p.add_argument("--force", action="store_true", help="regenerate even if the dataset is up to date")
    p.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1),
                   help="processes (one scenario each at a time)")
    p.add_argument("--channels", type=int, help="LiDAR beams (default of the preset: 32)")
    # underscores as OpenCOOD's tools; the hyphenated spellings of earlier releases still work
    p.add_argument("--azimuth_steps", "--azimuth-steps", type=int, help="rays per beam per turn (horizontal resolution)")
    p.add_argument("--rsu_negative_id", "--rsu-negative-id", action="store_true",
                   help="name the RSU folder -1 (V2XSet); opencoodx 0.1.19 then takes the RSU as ego "
                        "(opv2v layout only)")
    p.add_argument("--no_rsu", "--no-rsu", action="store_true", help="no roadside unit (opv2v layout only)")
    p.add_argument("--no_progress", "--no-progress", action="store_true", help="no progress bar")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """``revqom-make-data``; user errors end in one line (exit 2)."""
    return run_tool("revqom-make-data", make_data_main, None if argv is None else list(argv))


def make_data_main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    if args.layout == "dair" and (args.no_rsu or args.rsu_negative_id):
        print("revqom-make-data: --layout dair writes the RSU as the infrastructure side: "
              "--no_rsu / --rsu_negative_id do not apply", file=sys.stderr)
        return 2
    if args.out is None:
        args.out = DEFAULT_OUT[args.layout]
    cfg = make_preset(args.preset, seed=args.seed)
    cfg.layout = args.layout
    if args.channels:
        cfg.lidar.channels = args.channels
    if args.azimuth_steps:
        cfg.lidar.azimuth_steps = args.azimuth_steps
    cfg.rsu_negative_id = bool(args.rsu_negative_id)
    cfg.traffic.rsu = not args.no_rsu

    require("open3d")  # before any folder is touched
    from .dataset import generate_dataset

    try:
        proto = generate_dataset(cfg, args.out, force=args.force, workers=args.workers,
                                 progress=not args.no_progress)
    except FileExistsError as error:  # a folder that is not ours: the user's to resolve
        raise UsageError(str(error)) from error
    if proto.get("cached"):
        print(f"{args.out}: up to date (preset {args.preset}, layout {args.layout}, seed {args.seed}, generator "
              f"{proto['generator_version']}); nothing regenerated, use --force to regenerate")
        return 0
    print(f"{args.out}: wrote preset {args.preset} in the {args.layout} layout (seed {args.seed}) in "
          f"{proto['run']['seconds']} s with {proto['run']['workers']} worker(s)")
    for name, s in proto["splits"].items():
        v = next(iter(s["visibility"].values()))  # opv2v_range / dair_range
        print(f"  {name}: {s['scenarios']} scenarios x {s['frames_per_scenario']} frames = {s['frames']} frames, "
              f"{s['scans']} scans; GT/frame {v['gt_per_frame_mean']} (max {v['gt_per_frame_max']}); "
              f"< 5 ego points {v['share_ego_below_5']:.1%}, after fusion {v['share_fused_below_5']:.1%}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
