"""Generate a whole dataset (all splits), with caching through ``data_protocol.yaml``.

``data_protocol.yaml`` records the generator version, every parameter and seed (the file
layout, ``config.layout``: ``opv2v`` or ``dair``, included), the layout conventions and
visibility statistics. A later call with the same parameters finds it and returns
without regenerating; ``force=True`` regenerates. ``opv2v`` writes
:mod:`revqom_plugin.sim.writer`'s layout, ``dair`` the DAIR-V2X-C cooperative layout of
:mod:`revqom_plugin.sim.dair`, from the same simulated scenes.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import shutil
import sys
import time
from pathlib import Path
from typing import Any

import yaml

from ..formats.dair import split_file
from ..formats.yaml_files import load_yaml_file
from . import dair
from .presets import GENERATOR_VERSION, LAYOUTS, SimConfig, SplitConfig
from .writer import EGO_ID, MOVING_ID, PARKED_ID, RSU_ID, VISIBILITY_RANGES, generate_scenario

PROTOCOL = "data_protocol.yaml"

LAYOUT = {
    "name": "opv2v",
    "files": "<split>/<scenario>/<agent id>/<6-digit timestamp>.{pcd,yaml} "
             "(+ _object_ids.npy: int16 global vehicle id per point, -1 elsewhere)",
    "frames": "x forward, z up; lidar_pose [x, y, z, roll, yaw, pitch] in metres / degrees, "
              "OpenCOOD x_to_world convention; points in the sensor frame",
    "ego": "the first string-sorted agent folder: CAV 1000",
    "ids": {"ego": EGO_ID, "cavs": "1001-1003", "moving": f"{MOVING_ID}+", "parked": f"{PARKED_ID}+",
            "rsu": f"{RSU_ID} (or -1 with rsu_negative_id)"},
    "labels": "vehicles within label_radius of the agent with >= 1 point from some agent; "
              "vehicles[id].num_lidar_hits (this scan) and num_lidar_hits_per_agent",
    "intensity": "colors[:, 0] of the PCD (8-bit)",
    "seeding": "split seeds in config.splits; scenario i of a split draws from numpy "
               "SeedSequence([split.seed, i, crc32(split name)]), spawned into town / traffic / sensor "
               "streams: every scenario builds its own town, so splits share neither seeds nor layouts",
}


def _requested(cfg: SimConfig) -> dict[str, Any]:
    return {"generator_version": GENERATOR_VERSION, "config": cfg.to_dict()}


def load_protocol(out: Path | str) -> dict[str, Any] | None:
    path = Path(out) / PROTOCOL
    if not path.is_file():
        return None
    return load_yaml_file(path)


def _recorded_config(proto: dict[str, Any]) -> Any:
    config = proto.get("config")
    if isinstance(config, dict) and "layout" not in config:  # written before layouts existed: opv2v
        config = {**config, "layout": "opv2v"}
    return config


def is_up_to_date(cfg: SimConfig, out: Path | str) -> bool:
    """True when ``out`` holds a complete dataset generated with exactly ``cfg`` (layout included)."""
    proto = load_protocol(out)
    if not proto or not proto.get("complete"):
        return False
    req = _requested(cfg)
    return proto.get("generator_version") == req["generator_version"] and _recorded_config(proto) == req["config"]


def layout_info(cfg: SimConfig) -> tuple[dict[str, Any], dict[str, tuple[float, ...]]]:
    """The layout description and the visibility ranges of ``cfg.layout``."""
    if cfg.layout == "dair":
        return dair.LAYOUT, dair.VISIBILITY_RANGES
    return LAYOUT, VISIBILITY_RANGES


def output_paths(cfg: SimConfig, out: Path) -> list[Path]:
    """What ``cfg`` writes under ``out`` (but the protocol): split folders, or DAIR's tree."""
    if cfg.layout == "dair":
        return dair.output_paths(cfg, out)
    return [out / split.name for split in cfg.splits]


def _generate_one(cfg: SimConfig, split: SplitConfig, index: int, out: Path, frame_base: int,
                  on_frame: Any = None) -> dict[str, Any]:
    if cfg.layout == "dair":
        return dair.generate_dair_scenario(cfg, split, index, out, frame_base, on_frame=on_frame)
    return generate_scenario(cfg, split, index, out / split.name, on_frame=on_frame)


def _run_task(args: tuple[dict[str, Any], dict[str, Any], int, str, int]) -> dict[str, Any]:
    cfg_d, split_d, index, out, frame_base = args
    cfg = SimConfig.from_dict(cfg_d)
    return _generate_one(cfg, SplitConfig(**split_d), index, Path(out), frame_base)


def _merge_stats(summaries: list[dict[str, Any]], keys: Any) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key in keys:
        tot = {"gt": 0, "ego_below": 0, "fused_below": 0, "recovered": 0, "frames": 0, "max_gt": 0}
        for s in summaries:
            v = s["visibility"][key]
            for k in ("gt", "ego_below", "fused_below", "recovered", "frames"):
                tot[k] += v[k]
            tot["max_gt"] = max(tot["max_gt"], v["max_gt"])
        n = max(1, tot["gt"])
        out[key] = {"gt_vehicles": tot["gt"], "gt_per_frame_mean": round(tot["gt"] / max(1, tot["frames"]), 2),
                    "gt_per_frame_max": tot["max_gt"],
                    "share_ego_below_5": round(tot["ego_below"] / n, 4),
                    "share_fused_below_5": round(tot["fused_below"] / n, 4),
                    "share_recovered_by_fusion": round(tot["recovered"] / n, 4)}
    return out


def generate_dataset(cfg: SimConfig, out: Path | str, force: bool = False, workers: int = 1,
                     progress: bool = True) -> dict[str, Any]:
    """Write every split of ``cfg`` under ``out``; returns the protocol (``cached`` says
    whether an up-to-date dataset was found and nothing was written)."""
    out = Path(out)
    if cfg.layout not in LAYOUTS:
        raise ValueError(f"unknown layout {cfg.layout!r}; known: {LAYOUTS}")
    if cfg.layout == "dair" and not cfg.traffic.rsu:
        raise ValueError("the dair layout needs the roadside unit (the infrastructure side): traffic.rsu "
                         "must be true (no --no_rsu)")
    if not force and is_up_to_date(cfg, out):
        proto = load_protocol(out)
        proto["cached"] = True
        return proto
    bases = dair.frame_bases(cfg) if cfg.layout == "dair" else {}
    _clear_outputs(cfg, out, force)
    start = time.perf_counter()
    tasks = [(split, i) for split in cfg.splits for i in range(split.scenarios)]
    workers = max(1, min(int(workers), len(tasks)))
    results = _run_scenarios(cfg, out, tasks, bases, workers, progress)
    if cfg.layout == "dair":  # data_info.json and the split files, from every scenario's frames
        dair.finish_dataset(cfg, out, {split.name: [results[(split.name, i)] for i in range(split.scenarios)]
                                       for split in cfg.splits})
    proto = _protocol(cfg, results, time.perf_counter() - start, workers)
    with open(out / PROTOCOL, "w", encoding="utf-8") as f:
        yaml.safe_dump(proto, f, sort_keys=False, default_flow_style=None)
    proto["cached"] = False
    return proto


def _clear_outputs(cfg: SimConfig, out: Path, force: bool) -> None:
    """Remove what an earlier run wrote under ``out`` (of this or another layout) and the
    protocol, so an interrupted run never looks complete; refuse folders that are not ours."""
    out.mkdir(parents=True, exist_ok=True)
    had_protocol = (out / PROTOCOL).is_file()
    paths = output_paths(cfg, out)
    old = load_protocol(out) if had_protocol else None
    if old and isinstance(old.get("config"), dict):  # also what an earlier run of another layout wrote
        try:
            paths += [p for p in output_paths(SimConfig.from_dict(old["config"]), out) if p not in paths]
        except (TypeError, ValueError, KeyError):
            pass
    for d in paths:
        if d.exists():
            if not (had_protocol or force):
                raise FileExistsError(f"{d} exists but {out / PROTOCOL} does not: not ours? use force=True "
                                      "(--force) to overwrite")
            if d.is_dir():
                shutil.rmtree(d)
            else:
                d.unlink()
    (out / PROTOCOL).unlink(missing_ok=True)


def _run_scenarios(cfg: SimConfig, out: Path, tasks: list[tuple[SplitConfig, int]],
                   bases: dict[tuple[str, int], int], workers: int,
                   progress: bool) -> dict[tuple[str, int], dict[str, Any]]:
    """Simulate and write every (split, scenario index) of ``tasks``; their summaries."""
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=sum(split.frames for split, _ in tasks), unit="frame", desc="revqom-make-data",
                   file=sys.stderr)
    results: dict[tuple[str, int], dict[str, Any]] = {}
    if workers == 1:
        for split, i in tasks:
            results[(split.name, i)] = _generate_one(
                cfg, split, i, out, bases.get((split.name, i), 0),
                on_frame=(lambda: bar.update(1)) if bar else None)
    else:
        ctx = mp.get_context("fork" if "open3d" not in sys.modules and hasattr(os, "fork") else "spawn")
        args = [(cfg.to_dict(), vars(split).copy(), i, str(out), bases.get((split.name, i), 0))
                for split, i in tasks]
        with ctx.Pool(workers) as pool:
            for res, (split, i) in zip(pool.imap(_run_task, args), tasks, strict=True):
                results[(split.name, i)] = res
                if bar:
                    bar.update(split.frames)
    if bar:
        bar.close()
    return results


def _protocol(cfg: SimConfig, results: dict[tuple[str, int], dict[str, Any]], elapsed: float,
              workers: int) -> dict[str, Any]:
    """The data protocol written to ``PROTOCOL``: the request, the layout, every split's scenarios."""
    layout, ranges = layout_info(cfg)
    splits = {}
    for split in cfg.splits:
        summaries = [results[(split.name, i)] for i in range(split.scenarios)]
        splits[split.name] = {
            "seed": split.seed, "scenarios": split.scenarios, "frames_per_scenario": split.frames,
            "frames": split.scenarios * split.frames,
            "scans": sum(len(s["agents"]) * s["frames"] for s in summaries),
            "scenario_list": [{k: v for k, v in s.items() if k != "visibility"} for s in summaries],
            "visibility": _merge_stats(summaries, ranges),
        }
        if cfg.layout == "dair":
            splits[split.name]["split_file"] = split_file(split.name)
    return {
        **_requested(cfg),
        "complete": True,
        "layout": layout,
        "visibility_ranges": {k: list(v) for k, v in ranges.items()},
        "splits": splits,
        "run": {"seconds": round(elapsed, 1), "workers": workers},
    }
