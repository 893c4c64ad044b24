"""AP through OpenCOOD's matching (global sort, non-mutating) and the communication meter."""

from __future__ import annotations

import math

import pytest
import torch

pytest.importorskip("opencood")

from revqom_plugin.opencood.shims import apply_compat_shims  # noqa: E402
from revqom_plugin.opencood.meter import CommunicationMeter  # noqa: E402
from revqom_plugin.opencood.metrics import DetectionStats  # noqa: E402
from revqom_plugin.opencood.slots import SlotRecord  # noqa: E402


def corners(centres: list[tuple[float, float]]) -> torch.Tensor:
    """Axis-aligned 4 x 2 m cars at the given BEV centres, as OpenCOOD's [N, 8, 3] corners."""
    apply_compat_shims()
    from opencood.utils.box_utils import boxes_to_corners_3d

    boxes = torch.tensor([[x, y, 0.0, 1.5, 2.0, 4.0, 0.0] for x, y in centres])  # x y z h w l yaw
    return boxes_to_corners_3d(boxes, order="hwl")


def test_perfect_detections_give_ap_one_and_no_gt_gives_nan() -> None:
    stats = DetectionStats()
    gt = corners([(0, 0), (10, 0)])
    stats.add_frame(gt.clone(), torch.tensor([0.9, 0.8]), gt)
    summary = stats.summary()
    assert summary["ap50"] == pytest.approx(1.0) and summary["ap50_per_frame"] == pytest.approx(1.0)
    assert math.isnan(DetectionStats().average_precision(0.5))


def test_global_sort_differs_from_frame_order_and_does_not_mutate() -> None:
    stats = DetectionStats()
    # Frame 1: one false positive at high score; frame 2: one true positive at low score.
    stats.add_frame(corners([(50, 50)]), torch.tensor([0.95]), corners([(0, 0)]))
    stats.add_frame(corners([(20, 0)]), torch.tensor([0.10]), corners([(20, 0)]))
    # Frame 3: a true positive at a high score.
    stats.add_frame(corners([(30, 0)]), torch.tensor([0.99]), corners([(30, 0)]))
    first = stats.summary()
    second = stats.summary()
    assert first == second, "summary must not mutate the accumulated statistics"
    # Frame order: FP, TP(0.10), TP(0.99) -> precision 0, 1/2, 2/3; global: TP, FP, TP.
    assert first["ap50_per_frame"] == pytest.approx(2 / 3 * 2 / 3, rel=1e-6)
    assert first["ap50"] == pytest.approx(1 / 3 * 1.0 + 1 / 3 * 2 / 3, rel=1e-6)
    assert stats.num_frames == 3


def test_meter_counts_collaborators_messages_raw_and_selected_pixels() -> None:
    codec = CommunicationMeter()
    codec.add_frame([SlotRecord(3, 256, 4, 8, 18.0, senders=[1, 2], sent_bytes={1: 110, 2: 110})])  # row 0: ego
    summary = codec.summary()
    assert summary["bytes_per_agent_frame"] == 110 and summary["transmitting_agent_frames"] == 2
    assert summary["bits_per_pixel"] == pytest.approx(110 * 8 / 32)
    assert summary["compression_ratio"] == pytest.approx(32 * 256 * 32 / 8 / 110)

    raw = CommunicationMeter()
    raw.add_frame([SlotRecord(3, 256, 4, 8, 32.0 * 256, senders=[1, 2])])
    assert raw.summary()["bytes_per_agent_frame"] == 32 * 256 * 32 / 8
    assert raw.summary()["compression_ratio"] == 1.0

    alone = CommunicationMeter()
    alone.add_frame([SlotRecord(1, 256, 4, 8, 32.0 * 256)])
    assert alone.summary()["bytes_per_agent_frame"] == 0.0 and alone.frames == 1

    masks = torch.zeros(3, 1, 4, 8)
    masks[0] = 1  # the ego keeps everything: not transmitted
    masks[1, 0, :2, :4] = 1  # 8 selected pixels
    masks[2, 0, 0, 0] = 1  # 1 selected pixel
    selected = {1: int(masks[1].sum()), 2: int(masks[2].sum())}
    where2comm = CommunicationMeter()
    where2comm.add_frame([SlotRecord(3, 256, 4, 8, 32.0 * 256, senders=[1, 2], selected_pixels=selected)])
    assert where2comm.summary()["bytes_per_agent_frame"] == pytest.approx(9 * 256 * 4 / 2)
    assert where2comm.summary()["where2comm_selected_raw_bytes_per_agent_frame"] == pytest.approx(9 * 256 * 4 / 2)

    both = CommunicationMeter()
    both.add_frame([SlotRecord(3, 256, 4, 8, 18.0, senders=[1, 2], sent_bytes={1: 110, 2: 110},
                               selected_pixels=selected)])
    expected_bits = 9 * 18 + 2 * (32 + 8 * 38)
    assert both.summary()["bytes_per_agent_frame"] == pytest.approx(expected_bits / 8 / 2)
    assert both.summary()["dense_message_bytes_per_agent_frame"] == 110
    assert both.summary()["where2comm_selected_raw_bytes_per_agent_frame"] == pytest.approx(9 * 256 * 4 / 2)

    multi = CommunicationMeter()
    multi.add_frame([SlotRecord(2, 64, 8, 8, 6.0, senders=[1], sent_bytes={1: 86}),
                     SlotRecord(2, 128, 4, 4, 6.0, senders=[1], sent_bytes={1: 50})])
    assert multi.summary()["bytes_per_agent_frame"] == 136
    assert multi.summary()["bits_per_pixel"] == pytest.approx(136 * 8 / 64)
    assert CommunicationMeter().summary()["bytes_per_agent_frame"] == 0.0


def test_compare_table_adds_split_columns_only_when_evaluated() -> None:
    from revqom_plugin.experiments.compare import markdown_table

    base = {"method": "m", "K": 64, "bits_per_pixel": 18.0, "bytes_per_agent_frame": 100.0,
            "ap30": 0.5, "ap50": 0.4, "ap70": 0.1, "compression_ratio": 455.0}
    plain = markdown_table([base])
    assert "ego-visible" not in plain and "| m | 64 | 18.0 | 100 | 0.500 | 0.400 | 0.100 | 455x |" in plain
    split = markdown_table([base | {"ap50_ego_visible": 0.6, "ap50_collab_only": 0.25}])
    assert "AP@0.5 collab-only" in split and "| 0.600 | 0.250 | 455x |" in split
