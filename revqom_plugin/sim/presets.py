"""Parameters of the simulator and the presets ``ci``, ``small`` and ``full``.

Every number that changes the generated data lives in :class:`SimConfig`; the whole
config is written to ``data_protocol.yaml`` and compared on the next run (caching).
Units: metres, degrees, seconds, metres per second.
"""

from __future__ import annotations

import copy
from dataclasses import asdict, dataclass, field, fields, is_dataclass
from typing import Any

#: bump when the generated files change for the same parameters
GENERATOR_VERSION = "1.0.0"


@dataclass
class LidarConfig:
    """Spinning LiDAR (one per agent)."""

    channels: int = 32
    fov_up: float = 2.0  # degrees above the horizon (highest beam)
    fov_down: float = -25.0  # degrees (lowest beam)
    azimuth_steps: int = 1800  # rays per beam per turn (0.2 degrees)
    max_range: float = 120.0
    min_range: float = 0.5
    range_noise: float = 0.02  # metres, Gaussian, along the ray
    dropout_base: float = 0.03  # probability of losing a return at 0 m
    dropout_far: float = 0.30  # extra probability at max_range (grows with range squared)
    dropout_weak: float = 0.5  # extra probability for weak returns (intensity near 0)
    weak_intensity: float = 0.06  # intensity below which a return counts as weak
    intensity_noise: float = 0.02
    atmosphere: float = 0.004  # CARLA's attenuation rate: intensity *= exp(-a * range)
    mount_above_roof: float = 0.4  # sensor height above the CAV roof (OPV2V: ~1.9 m)
    rsu_height: tuple[float, float] = (4.0, 5.0)  # pole height range (sensor on top)
    rsu_fov_down: float = -30.0  # the RSU looks further down


@dataclass
class TownConfig:
    """Road grid, buildings, parking, street furniture, ground."""

    blocks: tuple[int, int] = (3, 4)  # blocks per axis (inclusive range), plus an outer ring
    block_size: tuple[float, float] = (55.0, 95.0)  # between road centre lines
    lane_width: float = 3.5
    two_lane_share: float = 0.35  # roads with two lanes per direction
    parking_lane_share: float = 0.7  # roads with parking lanes on both sides
    parking_lane_width: float = 2.4
    sidewalk: tuple[float, float] = (2.5, 4.0)
    block_kinds: tuple[float, float, float] = (0.62, 0.18, 0.2)  # buildings, parking lot, park
    building_height: tuple[float, float] = (4.0, 28.0)
    building_gap_share: float = 0.45  # gaps (alleys) between buildings
    wall_share: float = 0.5  # gaps closed by a low wall or fence (occluders at car height)
    ground_amplitude: float = 0.5  # metres, sum of the slope waves (gentle: grade <= ~2 %)
    ground_wavelength: tuple[float, float] = (140.0, 320.0)
    tree_share: float = 0.5  # road sides lined with trees
    distractor_slot_share: float = 0.04  # parking slots holding a container / crate / dumpster
    park_bushes: tuple[int, int] = (6, 16)


@dataclass
class TrafficConfig:
    """Vehicles: shapes, parked rows and lots, moving traffic, connected agents."""

    moving: tuple[int, int] = (22, 36)
    speed: tuple[float, float] = (3.0, 12.0)  # m/s
    stopped_share: float = 0.12  # moving-lane cars standing still (queues)
    turn_prob: tuple[float, float] = (0.2, 0.2)  # left, right at an intersection
    street_parking: tuple[float, float] = (0.12, 0.3)  # slot occupancy range per town
    lot_parking: tuple[float, float] = (0.25, 0.55)
    lot_random_yaw_share: float = 0.12
    van_share: float = 0.08
    truck_share: float = 0.04
    cavs: tuple[int, int] = (2, 4)  # connected vehicles (ego included), inclusive
    rsu: bool = True
    cav_max_distance: float = 60.0  # every agent stays this close to the ego
    box_padding: float = 0.04  # labelled half sizes exceed the mesh by this much


#: file layouts ``revqom-make-data`` writes (``SimConfig.layout``)
LAYOUTS = ("opv2v", "dair")


@dataclass
class DairConfig:
    """The DAIR-V2X-C cooperative layout (``layout: dair``), see :mod:`revqom_plugin.sim.dair`."""

    offset_share: float = 0.5  # probability that a scenario's infrastructure calib carries a system_error_offset
    offset_max: float = 1.0  # metres: delta_x, delta_y uniform in [-offset_max, offset_max]
    vehicle_frame_start: int = 0  # first vehicle frame id (6 digits)
    infra_frame_start: int = 500000  # first infrastructure frame id (differs from the vehicle's)
    infra_pcd_ascii: bool = True  # infrastructure point clouds in ascii PCD (vehicle: binary)


@dataclass
class SplitConfig:
    """One split: ``scenarios`` towns, ``frames`` timestamps each, its own seed."""

    name: str
    scenarios: int
    frames: int
    seed: int


@dataclass
class SimConfig:
    """Everything that determines the generated data."""

    preset: str = "custom"
    seed: int = 0
    splits: list[SplitConfig] = field(default_factory=list)
    lidar: LidarConfig = field(default_factory=LidarConfig)
    town: TownConfig = field(default_factory=TownConfig)
    traffic: TrafficConfig = field(default_factory=TrafficConfig)
    label_radius: float = 120.0  # OPV2V: vehicles within 120 m with >= 1 hit from some agent
    frame_dt: float = 0.1  # 10 Hz
    timestamp_start: int = 68
    timestamp_step: int = 2  # OPV2V numbering (CARLA ran at 20 Hz)
    rsu_negative_id: bool = False  # True: RSU folder "-1" (V2XSet); see writer docs
    write_object_ids: bool = True  # <timestamp>_object_ids.npy next to each scan
    max_gt_per_frame: int = 90  # OpenCOOD pads to max_num = 100 boxes: thin parked cars beyond
    layout: str = "opv2v"  # "opv2v" or "dair" (DAIR-V2X-C cooperative: ego vehicle + RSU only)
    dair: DairConfig = field(default_factory=DairConfig)  # used (and recorded) with layout "dair"

    def __post_init__(self) -> None:
        if self.layout not in LAYOUTS:
            raise ValueError(f"unknown layout {self.layout!r}; known: {LAYOUTS}")

    def to_dict(self) -> dict[str, Any]:
        """Plain dict of every parameter; ``dair`` only with ``layout: dair`` (it changes nothing else)."""
        d = _plain(asdict(self))
        if self.layout != "dair":
            del d["dair"]
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "SimConfig":
        d = copy.deepcopy(d)
        kw: dict[str, Any] = {}
        for f in fields(cls):
            if f.name not in d:
                continue
            v = d[f.name]
            if f.name == "splits":
                v = [SplitConfig(**s) for s in v]
            elif f.name in ("lidar", "town", "traffic", "dair"):
                sub = {"lidar": LidarConfig, "town": TownConfig, "traffic": TrafficConfig,
                       "dair": DairConfig}[f.name]
                v = sub(**{k: (tuple(x) if isinstance(x, list) else x) for k, x in v.items()})
            kw[f.name] = v
        return cls(**kw)


def _plain(obj: Any) -> Any:
    """Tuples to lists (yaml-friendly), recursively."""
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if is_dataclass(obj):
        return _plain(asdict(obj))
    return obj


def _splits(seed: int, train: tuple[int, int], validate: tuple[int, int], test: tuple[int, int]) -> list[SplitConfig]:
    # distinct seeds per split (and every scenario builds its own town from its seed)
    return [SplitConfig("train", *train, seed=seed * 1000 + 1),
            SplitConfig("validate", *validate, seed=seed * 1000 + 2),
            SplitConfig("test", *test, seed=seed * 1000 + 3)]


PRESETS = ("ci", "small", "full", "zoo")


def make_preset(name: str, seed: int = 0) -> SimConfig:
    """``ci``: seconds (3 + 2 + 2 frames, coarse LiDAR); ``small``: 200 / 50 / 50 frames;
    ``full``: 2000 / 500 / 500 frames; ``zoo``: the model zoo's benchmark (docs/results.md):
    2000 / 150 / 300 frames from 100 / 10 / 15 scenes of 20 frames, every scene with
    exactly 3 agents (the ego, one other CAV within 40 m, the RSU), so that a model with
    ``max_cav`` 3 sees every agent whose hits the labels count."""
    if name == "ci":
        cfg = SimConfig(preset="ci", seed=seed, splits=_splits(seed, (1, 3), (1, 2), (1, 2)))
        cfg.lidar.azimuth_steps = 720
        return cfg
    if name == "small":
        return SimConfig(preset="small", seed=seed, splits=_splits(seed, (10, 20), (5, 10), (5, 10)))
    if name == "full":
        return SimConfig(preset="full", seed=seed, splits=_splits(seed, (40, 50), (10, 50), (10, 50)))
    if name == "zoo":
        cfg = SimConfig(preset="zoo", seed=seed, splits=_splits(seed, (100, 20), (10, 15), (15, 20)))
        cfg.traffic.cavs = (2, 2)
        cfg.traffic.cav_max_distance = 40.0
        return cfg
    raise ValueError(f"unknown preset {name!r}; known: {PRESETS}")
