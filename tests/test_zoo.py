"""The model zoo: its plan, its report's verdicts, and every published checkpoint.

``test_every_published_checkpoint_loads_strictly_and_evaluates`` runs over the folders of
the repository's ``zoo/``: each checkpoint is loaded strictly into the model its
``config.yaml`` builds and evaluated on one frame of a tiny data set.
"""

from __future__ import annotations

import json
import re
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from support.context_networks import K, structured_maps

from revqom_plugin.codec import Link
from revqom_plugin.experiments import zoo, zoo_report
from revqom_plugin.opencood.metrics import VISIBILITY_SUBSETS_VERSION
from revqom_plugin.plots.rate_accuracy import point_label
from revqom_plugin.shipped_hypes import shipped_hypes_file

REPOSITORY_ZOO = Path(__file__).resolve().parents[1] / "zoo"
PUBLISHED = sorted(p.parent for p in REPOSITORY_ZOO.glob("*/recipe.yaml"))


def test_every_model_is_trained_after_the_one_it_starts_from() -> None:
    names = [entry.name for entry in zoo.ZOO]
    assert len(names) == len(set(names))
    for position, entry in enumerate(zoo.ZOO):
        assert shipped_hypes_file(f"synthetic/{entry.stem}.yaml").is_file()
        if entry.init_from is not None:
            assert entry.init_from in names[:position], entry.name
    assert {e.tag for e in zoo.zoo_by_name()["where2comm"].evaluations} >= {"thre0.001", "thre0.6"}


def test_fine_tunes_decay_their_lr_and_the_own_ego_family_keeps_the_ego_map(tmp_path: Path) -> None:
    from revqom_plugin.opencood.hypes import load_hypes

    known = zoo.zoo_by_name()
    for seed in zoo.SEEDS:
        for name in (zoo.control_name(seed), zoo.revqom_name(seed), zoo.own_ego_name(seed)):
            entry = known[name]
            assert (entry.init_from, entry.seed, entry.steps) == (zoo.FINE_TUNE_BASE, seed, zoo.FINE_TUNE_STEPS)
            hypes = load_hypes(zoo.zoo_hypes(entry, tmp_path / "data", tmp_path / "runs")[0])
            assert hypes["optimizer"]["lr"] == zoo.FINE_TUNE_LR
            assert hypes["lr_scheduler"] == zoo.FINE_TUNE_SCHEDULE
            revqom = hypes["model"]["args"].get("revqom")
            assert (revqom or {}).get("keep_ego_features", False) == (name == zoo.own_ego_name(seed))
            if name != zoo.control_name(seed):  # the block is updated, not replaced
                assert revqom["codebook_size"] == 64 and revqom["num_stages"] == 3
    assert known[zoo.FINE_TUNE_BASE].steps == zoo.BASE_DECAY_STEPS
    assert known[zoo.FINE_TUNE_BASE].init_from == "cobevt_raw"


def test_each_setting_of_the_sweep_changes_one_thing_of_the_long_revqom_s(tmp_path: Path) -> None:
    import dataclasses

    from revqom_plugin.opencood.hypes import load_hypes

    known = zoo.zoo_by_name()
    fields = {f.name for f in dataclasses.fields(zoo_report.Recipe)}
    codec = lambda entry: load_hypes(zoo.zoo_hypes(entry, tmp_path / "data", tmp_path / "runs")[0])[  # noqa: E731
        "model"]["args"]["revqom"]
    reference = codec(known[zoo.LONG_REVQOM])
    expected = {"k4": {"codebook_size": 4}, "k256": {"codebook_size": 256}, "k1024": {"codebook_size": 1024},
                "alpha_099": {"ema_alpha": 0.99}, "alpha_001": {"ema_alpha": 0.01}, "nq2": {"num_stages": 2}, "nq4": {"num_stages": 4},
                "k16": {"codebook_size": 16}, "crr4": {"channel_reduction_ratio": 4},
                "crr16": {"channel_reduction_ratio": 16}}
    tries = {"cobevt_revqom_k64_long_norecon": {"recon_weight": 0.0},
             "cobevt_revqom_k64_long_decoder3x3": {"decoder_kernel_size": 3},
             "cobevt_revqom_k64_long_batchnorm": {"normalization": "batch"},
             "cobevt_revqom_k64_long_warmup50": {"codec_warmup_steps": 50},
             "cobevt_revqom_k64_long_batchnorm_decoder3x3": {"normalization": "batch", "decoder_kernel_size": 3}}
    assert set(zoo.LONG_SETTINGS) == set(expected) and set(expected) <= fields
    assert set(zoo.GAP_TRIES) == set(tries)
    changes = {**{zoo.LONG_SETTINGS[role]: change for role, change in expected.items()}, **tries}
    for name, change in changes.items():
        entry = known[name]
        assert (entry.init_from, entry.seed, entry.steps, entry.lr) == (
            zoo.FINE_TUNE_BASE, 0, zoo.BASELINE_ADAPTATION_STEPS, zoo.FINE_TUNE_LR)
        assert zoo.long_references()[name] == zoo.LONG_CONTROL
        changed = {key: value for key, value in codec(entry).items() if reference.get(key) != value}
        assert changed == change, name


def test_frozen_network_codecs_start_from_the_longer_control_and_train_only_the_codec(tmp_path: Path) -> None:
    from revqom_plugin.opencood.hypes import load_hypes

    known = zoo.zoo_by_name()
    codec = lambda entry: load_hypes(zoo.zoo_hypes(entry, tmp_path / "data", tmp_path / "runs")[0])[  # noqa: E731
        "model"]["args"]["revqom"]
    for stem, joint in ((zoo.FROZEN_NETWORK_REVQOM, zoo.LONGER_REVQOM), (zoo.FROZEN_NETWORK_BEST_TRY, zoo.LONGER_BEST_TRY)):
        for seed in zoo.FROZEN_NETWORK_SEEDS:
            entry = known[zoo.seeded_name(stem, seed)]
            assert (entry.init_from, entry.seed, entry.steps) == (zoo.LONGER_CONTROL, seed, zoo.LONGER_STEPS)
            assert zoo.long_references()[entry.name] == zoo.LONGER_CONTROL
            changed = {k: v for k, v in codec(entry).items() if codec(known[joint]).get(k) != v}
            assert changed == {"freeze_network": True}, entry.name
            assert {e.tag for e in entry.evaluations} == {"", "raw_messages"}
    for seed in zoo.FROZEN_NETWORK_SEEDS:
        k4, k64 = (known[zoo.seeded_name(name, seed)] for name in (zoo.FROZEN_NETWORK_BEST_TRY_K4, zoo.FROZEN_NETWORK_BEST_TRY))
        assert (k4.init_from, k4.seed, k4.steps) == (k64.init_from, k64.seed, k64.steps)
        assert {k: v for k, v in codec(k4).items() if codec(k64).get(k) != v} == {"codebook_size": 4}
        assert zoo.long_references()[k4.name] == zoo.LONGER_CONTROL


def test_the_second_stage_fine_tunes_each_frozen_network_seed_with_its_network_against_a_control_as_long(
        tmp_path: Path) -> None:
    from revqom_plugin.opencood.hypes import load_hypes

    known = zoo.zoo_by_name()
    hypes = lambda entry: load_hypes(zoo.zoo_hypes(entry, tmp_path / "data", tmp_path / "runs")[0])  # noqa: E731
    control = known[zoo.SECOND_STAGE_CONTROL]
    assert (control.init_from, control.steps, control.lr) == (zoo.LONGER_CONTROL, zoo.SECOND_STAGE_STEPS,
                                                              zoo.SECOND_STAGE_LR)
    assert "revqom" not in hypes(control)["model"]["args"]
    assert zoo.long_references()[control.name] == zoo.LONGER_CONTROL
    assert set(zoo.SECOND_STAGES) == {zoo.FROZEN_NETWORK_REVQOM, zoo.FROZEN_NETWORK_BEST_TRY, zoo.FROZEN_NETWORK_BEST_TRY_K4}
    for first in zoo.SECOND_STAGES:
        for seed in zoo.FROZEN_NETWORK_SEEDS:
            entry = known[zoo.seeded_name(zoo.SECOND_STAGES[first], seed)]
            stage_one = known[zoo.seeded_name(first, seed)]
            assert (entry.init_from, entry.seed, entry.steps) == (stage_one.name, seed, zoo.SECOND_STAGE_STEPS)
            assert hypes(entry)["optimizer"]["lr"] == zoo.SECOND_STAGE_LR == hypes(control)["optimizer"]["lr"]
            codec, frozen = hypes(entry)["model"]["args"]["revqom"], hypes(stage_one)["model"]["args"]["revqom"]
            assert {k: v for k, v in frozen.items() if codec.get(k) != v} == {"freeze_network": True}
            assert not codec.get("freeze_network", False)
            assert zoo.long_references()[entry.name] == zoo.SECOND_STAGE_CONTROL
            assert entry.stem == stage_one.stem
            extra = {e.tag for e in entry.evaluations} - {e.tag for e in stage_one.evaluations}
            assert {e.tag for e in stage_one.evaluations} <= {e.tag for e in entry.evaluations}
            budgets = {e.tag for e in (*zoo.BUDGET_EVALUATIONS, *zoo.STAGES_FILL, *zoo.BUNDLED_CONTEXT_STAGES_FILL,
                                       *zoo.CONTEXT_PREFIXES)} | {zoo.CONTEXT.tag} | \
                ({zoo.NOTHING_SENT.tag, *(e.tag for e in zoo.LARGE_TILES), zoo.ENTROPY.tag,
                  *(e.tag for e in zoo.CONTEXT_STAGES_FILL)} if seed == 0 else set())
            k4_context = {zoo.CONTEXT.tag} if seed == 0 else set()
            assert extra == {zoo.FROZEN_NETWORK_BEST_TRY: budgets, zoo.FROZEN_NETWORK_BEST_TRY_K4: k4_context}.get(first, set())


def _fake_evaluation(folder: Path, hits: list[bool], codec: str = "none", tag: str = "", ego_visible: bool = False,
                     ious: tuple[str, ...] = ("0.5", "0.7"), **summary: object) -> None:
    """An evaluation of one detection per frame, a true positive where ``hits`` says so; the
    collaboration-only subset (and with ``ego_visible`` the ego-visible one) the same frames, at
    each IoU of ``ious``."""
    frames = [[[1 if hit else 0], [0 if hit else 1], [0.9], 1] for hit in hits]
    folder.mkdir(parents=True, exist_ok=True)
    suffix = f"_{tag}" if tag else ""
    subsets = ("all", "collab_only", "ego_visible") if ego_visible else ("all", "collab_only")
    (folder / f"eval_frames{suffix}.json").write_text(json.dumps({subset: {iou: frames for iou in ious}
                                                                  for subset in subsets}))
    (folder / f"eval_summary{suffix}.json").write_text(json.dumps({
        "codec": codec, "ap50": sum(hits) / len(hits), "bytes_per_agent_frame": 100.0,
        "visibility_subsets_version": VISIBILITY_SUBSETS_VERSION, **summary}))


def _fake_finished_run(folder: Path, epochs: int, seconds: float) -> None:
    """What a finished zoo training leaves beside its evaluation: config, zoo_run.json, checkpoint."""
    (folder / "config.yaml").write_text("root_dir: /elsewhere/train\nvalidate_dir: /elsewhere/validate\n")
    (folder / "zoo_run.json").write_text(json.dumps({"epochs": epochs, "seconds": seconds}))
    (folder / f"net_epoch{epochs}.pth").write_bytes(b"weights")


def test_no_table_or_claim_shows_collaboration_only_numbers_of_an_older_rule(tmp_path: Path) -> None:
    frames = 40
    _fake_evaluation(tmp_path / "cobevt_raw_finetuned", [True] * frames, ap50_collab_only=0.5,
                     recall50_collab_only=0.6, num_gt_collab_only=110)
    _fake_evaluation(tmp_path / "no_collaboration", [i % 2 == 0 for i in range(frames)], ap50_collab_only=0.4,
                     recall50_collab_only=0.1,
                     visibility_subsets_version=1)  # the ego's own car counted as collaboration-only
    found = zoo_report.load_zoo(tmp_path)
    old = found["no_collaboration"][""]
    assert "ap50_collab_only" not in old.summary and "collab_only" not in old.matches and "all" in old.matches
    assert "collab_only" in found["cobevt_raw_finetuned"][""].matches
    rows = {line.split(" | ")[0].lstrip("| "): line for line in zoo_report.main_table(found, {}).splitlines()}
    assert rows["no_collaboration"].endswith("| - |")
    assert rows["cobevt_raw_finetuned"].endswith("| 0.500 [-, -] |")
    claim_a = next(line for line in zoo_report.claims_table(found, ["cobevt_raw_finetuned"]).splitlines()
                   if line.startswith("| (a)"))
    assert "on collaboration-only objects - |" in claim_a and "points [+" in claim_a  # the gain on all objects stands
    differences = zoo_report.control_differences(found, ["cobevt_raw_finetuned"]).splitlines()[2]
    assert differences.startswith("| no_collaboration |") and differences.endswith("| - |")
    families = {"both": ["cobevt_raw_finetuned", "no_collaboration"]}
    assert zoo_report.seed_table(found, families).splitlines()[2].endswith("| - | - |")  # no mean of one of two
    visibility = zoo_report.visibility_table(found, {"cobevt_raw_finetuned": "control"}).splitlines()
    assert visibility[2] == "| control | - | - | 0.500 [-, -] | 0.600 | 110 |" and len(visibility) == 5
    assert visibility[4].startswith("1 model was last evaluated under an older subset rule")


def test_claims_table_gives_verdicts_from_paired_differences(tmp_path: Path) -> None:
    frames = 60
    _fake_evaluation(tmp_path / "cobevt_raw", [True] * frames)
    _fake_evaluation(tmp_path / "no_collaboration", [i % 4 == 0 for i in range(frames)])
    for seed in range(3):  # as good as raw on every frame
        _fake_evaluation(tmp_path / f"cobevt_revqom_k64_seed{seed}", [True] * frames, codec="revqom")
    _fake_evaluation(tmp_path / "cobevt_revqom_k4", [i % 2 == 0 for i in range(frames)], codec="revqom")

    verdicts = _verdicts(zoo_report.claims_table(zoo_report.load_zoo(tmp_path)))
    assert verdicts["(a)"] == "confirmed"  # +75 points on every resampling
    assert verdicts["(b)"] == "confirmed"  # equal on every frame, seed std 0
    assert verdicts["(c)"] == "refuted"  # 50 points below raw
    assert verdicts["(d)"] == verdicts["(e)"] == verdicts["(f)"] == "not tested"

    _fake_evaluation(tmp_path / zoo.CONTROL, [i % 2 == 0 for i in range(frames)])  # the fine-tuned control
    table = zoo_report.claims_table(zoo_report.load_zoo(tmp_path), [zoo.control_name(s) for s in zoo.SEEDS])
    assert "Reference of (b) and (c): raw CoBEVT with the same fine-tuning" in table
    verdicts = _verdicts(table)
    assert verdicts["(b)"] == "confirmed"  # above the control on every resampling: no loss
    assert verdicts["(c)"] == "confirmed"  # K=4 equals the control on every frame (refuted against raw above)


def test_claim_b_gets_a_row_per_recipe_each_seed_against_that_recipe_s_control(tmp_path: Path) -> None:
    frames = 60
    _fake_evaluation(tmp_path / zoo.CONTROL, [True] * frames)
    _fake_evaluation(tmp_path / zoo.LONG_CONTROL, [i % 2 == 0 for i in range(frames)])
    for seed in zoo.SEEDS:  # short: half the control's hits; long: as good as the long control
        _fake_evaluation(tmp_path / zoo.revqom_name(seed), [i % 2 == 0 for i in range(frames)], codec="revqom")
        _fake_evaluation(tmp_path / zoo.long_revqom_name(seed), [i % 2 == 0 for i in range(frames)], codec="revqom")
    recipes = {"short": zoo_report.Recipe([zoo.revqom_name(s) for s in zoo.SEEDS], [zoo.CONTROL]),
               "long": zoo_report.Recipe([zoo.long_revqom_name(s) for s in zoo.SEEDS], [zoo.LONG_CONTROL])}
    table = zoo_report.claims_table(zoo_report.load_zoo(tmp_path), [zoo.CONTROL], recipes)
    rows = {line.split(" | ")[0].lstrip("| "): line for line in table.splitlines() if line.startswith("| (b)")}
    short, long = (next(row for claim, row in rows.items() if claim.endswith(label)) for label in ("short", "long"))
    assert short.endswith("| refuted |") and f"seed 2 - {zoo.CONTROL}:" in short
    assert long.endswith("| confirmed |") and f"seed 1 - {zoo.LONG_CONTROL}: +0.0 points" in long
    report = zoo_report.where2comm_comparison(zoo_report.load_zoo(tmp_path), {"long": recipes["long"].seeds})
    assert "No Where2comm curve" in report  # the fakes have none: said, not raised


def test_setting_claims_count_a_difference_only_beyond_its_interval_and_the_seed_spread(tmp_path: Path) -> None:
    frames = 80
    hits = lambda count: [i < count for i in range(frames)]  # noqa: E731 - a hit on the first count frames
    names = zoo.LONG_SETTINGS
    _fake_evaluation(tmp_path / zoo.LONG_CONTROL, [True] * frames)
    for seed, share in zip(zoo.SEEDS, (50, 48, 46)):  # seed spread: 4 of 80 frames, 5 points
        _fake_evaluation(tmp_path / zoo.long_revqom_name(seed), hits(share), codec="revqom")
    _fake_evaluation(tmp_path / names["alpha_099"], hits(47), codec="revqom")  # 3.75 points below: within the spread
    _fake_evaluation(tmp_path / names["alpha_001"], hits(30), codec="revqom")  # 25 points below: beyond both
    _fake_evaluation(tmp_path / names["nq2"], hits(20), codec="revqom")  # far below n_q = 3
    _fake_evaluation(tmp_path / names["nq4"], hits(70), codec="revqom")  # far above: n_q = 3 is not the best
    _fake_evaluation(tmp_path / names["k256"], hits(60), codec="revqom")
    _fake_evaluation(tmp_path / names["k1024"], hits(30), codec="revqom")
    _fake_evaluation(tmp_path / names["k4"], hits(10), codec="revqom")
    _fake_evaluation(tmp_path / names["k16"], hits(79), codec="revqom")  # 1.25 points below the control
    _fake_evaluation(tmp_path / names["crr16"], hits(30), codec="revqom")  # far below C_rr = 8
    _fake_evaluation(tmp_path / names["crr4"], hits(52), codec="revqom")  # 2.5 points above: within the spread
    _fake_evaluation(tmp_path / zoo.LONG_NO_COLLABORATION, hits(40))
    recipe = zoo_report.Recipe([zoo.long_revqom_name(s) for s in zoo.SEEDS], [zoo.LONG_CONTROL],
                               zoo.LONG_NO_COLLABORATION, **names)
    found = zoo_report.load_zoo(tmp_path)
    table = zoo_report.claims_table(found, [zoo.CONTROL], {"long": recipe})
    rows = [(line.split(" | ")[0].lstrip("| "), line.split(" | ")[-1].rstrip(" |")) for line in table.splitlines()
            if line.startswith("| (")]
    verdicts = _verdicts(table)
    assert verdicts["(a)"] == "confirmed" and f"{zoo.LONG_CONTROL} - {zoo.LONG_NO_COLLABORATION}: +50.0" in table
    assert [v for claim, v in rows if claim.startswith("(d)")] == [
        "not separable (as in the formula)",  # alpha 0.99: 3.75 points < the 5-point seed spread
        "confirmed (as the decay of standard VQ)"]  # alpha 0.01
    assert [v for claim, v in rows if claim.startswith("(e)")] == [
        "refuted (n_q)",  # n_q = 4 beats n_q = 3 beyond both
        "confirmed (C_rr)"]  # C_rr 8 beats C_rr 16 beyond both; C_rr 4 above it, but within the spread
    assert verdicts["(f)"] == "confirmed"  # K=256 37.5 points over K=1024
    assert [v for claim, v in rows if claim.startswith("(c)")] == [
        "refuted",  # K=4 87.5 points below the control
        "confirmed"]  # K=16 1.25 points below: within 8 points over the frames
    assert "seed spread of ReVQom-S 5.0 points" in table and "C_r = 16, which is C_rr 8" in table
    assert zoo_report.separation((0.04, 0.01, 0.07), 0.05) == 0 and zoo_report.separation((0.06, 0.01, 0.1), 0.05) == 1
    assert zoo_report.separation((-0.06, -0.1, -0.01), 0.05) == -1

    rows = zoo_report.settings_table(found, recipe, {names["k4"]: "K=4"}).splitlines()
    assert len(rows) == 2 + 11  # K = 4, 16, 64 (seed 0), 256, 1024; alpha 0.99 and 0.01, n_q 2 and 4, C_rr 4 and 16
    k4_row = next(row for row in rows if row.startswith("| K=4 |")).split(" | ")
    assert k4_row[-2].startswith("-50.0 points") and k4_row[-1].startswith("-87.5 points")  # - seed 0, - control
    assert "| - |" in next(row for row in rows if row.startswith(f"| {zoo.LONG_REVQOM} |"))  # itself: no difference
    assert "No K sweep" in zoo_report.settings_table(found, zoo_report.Recipe([], []), {})


def test_seeded_settings_are_held_against_revqom_s_of_their_seed_and_count_only_on_every_seed(
        tmp_path: Path) -> None:
    frames = 80
    hits = lambda count: [i < count for i in range(frames)]  # noqa: E731 - a hit on the first count frames
    seeded = zoo.seeded_settings()
    assert set(seeded) == set(zoo.SEEDED_SETTINGS) and all(len(names) == len(zoo.SETTING_SEEDS) for names in seeded.values())
    known = zoo.zoo_by_name()
    for role, names in seeded.items():
        assert names[0] == zoo.LONG_SETTINGS[role]
        for seed, name in zip(zoo.SETTING_SEEDS, names):  # one recipe, only the seed differs
            entry, first = known[name], known[names[0]]
            assert (entry.seed, entry.stem, entry.model_args, entry.init_from, entry.steps) == (
                seed, first.stem, first.model_args, first.init_from, first.steps)
            assert zoo.long_references()[name] == zoo.long_control_name(seed)
    _fake_evaluation(tmp_path / zoo.long_control_name(0), [True] * frames)
    _fake_evaluation(tmp_path / zoo.long_control_name(1), hits(70))
    for seed, share in zip(zoo.SEEDS, (50, 48, 46)):  # seed spread: 5 points
        _fake_evaluation(tmp_path / zoo.long_revqom_name(seed), hits(share), codec="revqom")
    shares = {"alpha_099": (30, 47),  # seed 0 25 points below ReVQom-S, seed 1 1.25: not on every seed
              "nq2": (20, 20),  # far below n_q = 3 on both seeds
              "nq4": (50, 48),  # equal to n_q = 3 on both
              "crr4": (70, 40),  # above C_rr 8 on seed 0, below it on seed 1
              "k256": (60, 60), "k1024": (30, 60)}  # K=256 above K=1024 on seed 0 only
    for role, by_seed in shares.items():
        for name, share in zip(seeded[role], by_seed):
            _fake_evaluation(tmp_path / name, hits(share), codec="revqom")
    _fake_evaluation(tmp_path / zoo.LONG_SETTINGS["crr16"], hits(30), codec="revqom")  # one seed, 25 points below
    recipe = zoo_report.Recipe([zoo.long_revqom_name(s) for s in zoo.SEEDS],
                               [zoo.long_control_name(s) for s in zoo.SEEDS], **zoo.LONG_SETTINGS,
                               seeded_settings=seeded)
    found = zoo_report.load_zoo(tmp_path)
    table = zoo_report.claims_table(found, [zoo.LONG_CONTROL], {"long": recipe})
    rows = {line.split(" | ")[1]: line.split(" | ")[-1].rstrip(" |") for line in table.splitlines()
            if line.startswith("| (")}
    alpha = next(numbers for numbers in rows if numbers.startswith("alpha 0.8 - alpha 0.99"))
    assert alpha.startswith("alpha 0.8 - alpha 0.99: seed 0 +25.0 points") and "; seed 1 +1.2 points" in alpha
    assert "mean +13.1 points" in alpha and "over seeds, each difference between models of one seed" in alpha
    assert rows[alpha] == "not separable (as in the formula)"  # seed 0 alone would confirm it
    stages = {verdict for numbers, verdict in rows.items() if numbers.startswith(("n_q", "C_rr"))}
    assert stages == {"confirmed (n_q)", "confirmed (C_rr)"}  # n_q 2 below on both seeds, n_q 4 level on both
    crr = next(numbers for numbers in rows if numbers.startswith("C_rr"))
    assert crr.startswith("C_rr 8 - C_rr 16: +25.0 points") and "C_rr 8 - C_rr 4: seed 0 -25.0 points" in crr
    assert "seed spread of ReVQom-S 5.0 points; over seeds, each difference" in crr  # one difference of one seed, one over two
    k1024 = next(numbers for numbers in rows if numbers.startswith("K=256 - K=1024"))
    assert "seed 0 +37.5 points" in k1024 and "seed 1 +0.0 points" in k1024 and rows[k1024] == "not separable"

    lines = zoo_report.settings_table(found, recipe, {}).splitlines()
    order = [line.split(" | ")[0].lstrip("| ") for line in lines[2:]]
    assert order[order.index(zoo.LONG_SETTINGS["k256"]) + 1] == seeded["k256"][1]  # seed 1 right after seed 0
    later = next(line for line in lines if line.startswith(f"| {seeded['k256'][1]} |")).split(" | ")
    assert later[-2].startswith("+15.0 points") and later[-1].startswith("-12.5 points")  # its seed's ReVQom-S, control
    revqom_s = [line.split(" | ") for line in lines if line.startswith(f"| {zoo.long_revqom_name(1)} |")]
    assert len(revqom_s) == 1 and revqom_s[0][-2] == "-" and revqom_s[0][-1].startswith("-27.5 points")  # 48 - 70
    assert zoo.long_revqom_name(2) not in order  # no setting has a third seed
    points = zoo_report.plot_points(found, {}, {}, {"long": recipe})
    assert {point["method"] for point in points}.isdisjoint(recipe.later_seeds())
    sweep = [point for point in points if point["method"] == "ReVQom K sweep, long"]
    assert len(sweep) == 3  # seed 0's K = 64, 256 and 1024


def test_plot_joins_a_sweep_but_not_single_revqom_models_of_different_recipes(tmp_path: Path) -> None:
    for name in ("cobevt_revqom_k4", zoo.LONGER_REVQOM, zoo.LONG_REVQOM, zoo.LONG_SETTINGS["k256"]):
        _fake_evaluation(tmp_path / name, [True] * 10, codec="revqom")
    for name in (zoo.LONG_CONTROL, zoo.LONGER_CONTROL):
        _fake_evaluation(tmp_path / name, [True] * 10, codec="raw")
    recipe = zoo_report.Recipe([zoo.LONG_REVQOM], [zoo.LONG_CONTROL], k4=zoo.LONG_SETTINGS["k4"],
                               k256=zoo.LONG_SETTINGS["k256"])
    found = zoo_report.plot_points(zoo_report.load_zoo(tmp_path), {}, {}, {"long": recipe})
    points = {p["method"]: p for p in found}
    lines = lambda point: point.get("family") or point["codec"]  # noqa: E731 - how the plot joins points
    assert lines(points["cobevt_revqom_k4"]) != lines(points[zoo.LONGER_REVQOM])  # two recipes: not one line
    sweep = [p for p in found if p["method"] == "ReVQom K sweep, long"]
    assert len(sweep) == 2 and len({lines(p) for p in sweep}) == 1  # K = 64 (seed 0) and K = 256: one curve
    assert lines(points[zoo.LONG_CONTROL]) == lines(points[zoo.LONGER_CONTROL]) == "raw"


def test_tries_are_held_against_revqom_s_beyond_its_seed_spread_and_left_off_the_plot(tmp_path: Path) -> None:
    frames = 40
    long_seeds = [zoo.long_revqom_name(seed) for seed in zoo.SEEDS]
    for name, first in zip(long_seeds, (0, 0, 1)):
        _fake_evaluation(tmp_path / name, [i % 2 == first for i in range(frames)], codec="revqom", ego_visible=True)
    _fake_evaluation(tmp_path / zoo.LONG_CONTROL, [True] * frames, ego_visible=True)
    better, same, *untrained = zoo.GAP_TRIES
    _fake_evaluation(tmp_path / better, [True] * frames, codec="revqom", ego_visible=True)
    _fake_evaluation(tmp_path / same, [i % 2 == 0 for i in range(frames)], codec="revqom", ego_visible=True)
    found = zoo_report.load_zoo(tmp_path)
    recipe = zoo_report.Recipe(long_seeds, [zoo.LONG_CONTROL], tries=tuple(zoo.GAP_TRIES))
    rows = {line.split(" | ")[0].lstrip("| "): line for line in zoo_report.tries_table(found, recipe, {}).splitlines()}
    assert set(rows) >= {better, same} and not set(untrained) & set(rows)  # untrained tries: no row
    assert rows[better].endswith("| better | +0.0 points [+0.0, +0.0] |")  # equals the control on every frame
    assert rows[same].count("+0.0 points [+0.0, +0.0]") == 3 and "| not separable |" in rows[same]
    assert "No try" in zoo_report.tries_table(found, zoo_report.Recipe(long_seeds, [zoo.LONG_CONTROL]), {})
    assert "Seed spread of ReVQom-S (max - min over its seeds):" in zoo_report.tries_table(found, recipe, {})
    one_seed = zoo_report.Recipe(long_seeds[:1], [zoo.LONG_CONTROL], tries=tuple(zoo.GAP_TRIES))
    assert "not measured (one seed)" in zoo_report.tries_table(found, one_seed, {})
    methods = {p["method"] for p in zoo_report.plot_points(found, {}, {}, {"long": recipe})}
    assert not methods & set(zoo.GAP_TRIES)


def test_paired_differences_reuse_each_model_s_draws_and_equal_the_paired_bootstrap(tmp_path: Path) -> None:
    from revqom_plugin.opencood.metrics import paired_bootstrap_difference

    _fake_evaluation(tmp_path / "a", [i % 3 != 0 for i in range(60)])
    _fake_evaluation(tmp_path / "b", [i % 2 == 0 for i in range(60)])
    _fake_evaluation(tmp_path / "shorter", [True] * 59)
    found = zoo_report.plain_evaluations(zoo_report.load_zoo(tmp_path))
    a, b = found["a"], found["b"]
    assert zoo_report.paired(a, b) == pytest.approx(paired_bootstrap_difference(a.frames(), b.frames()))
    assert a.draws() is a.draws()  # computed once, whatever it is paired with
    with pytest.raises(ValueError, match="different numbers of frames"):
        zoo_report.paired(a, found["shorter"])


def test_seed_table_and_own_ego_comparison_pair_each_seed_with_its_control(tmp_path: Path) -> None:
    frames = 40
    for seed in zoo.SEEDS:
        _fake_evaluation(tmp_path / zoo.control_name(seed), [True] * frames, ap50_collab_only=0.5)
        _fake_evaluation(tmp_path / zoo.revqom_name(seed), [i % 2 == 0 for i in range(frames)], codec="revqom")
    _fake_evaluation(tmp_path / zoo.own_ego_name(0), [True] * frames, codec="revqom")
    found = zoo_report.load_zoo(tmp_path)
    families = {"control": [zoo.control_name(s) for s in zoo.SEEDS], "ReVQom-S": [zoo.revqom_name(s) for s in zoo.SEEDS],
                "own ego": [zoo.own_ego_name(s) for s in zoo.SEEDS]}
    rows = {line.split(" | ")[0].lstrip("| "): line for line in zoo_report.seed_table(found, families).splitlines()}
    assert "| 1.000 / 1.000 / 1.000 | 1.000 | 0.0 points | - | 0.500 |" in rows["control"]
    assert "| 1.000 | 1.000 | - |" in rows["own ego"]  # one seed: no spread
    comparison = zoo_report.own_ego_comparison(found, families["control"])
    seed_rows = [line for line in comparison.splitlines() if line.startswith("| 0 |")]
    assert len(seed_rows) == 1 and "| 0 | +" in seed_rows[0]  # own ego above ReVQom-S
    assert "+0.0 points [+0.0, +0.0]" in seed_rows[0]  # own ego equals the control on every frame
    assert "No own-ego" in zoo_report.own_ego_comparison(found, [])
    points = {p["family"]: p for p in zoo_report.seed_family_points(found, families)}
    assert points["ReVQom-S"]["ap50"] == pytest.approx(0.5) and points["ReVQom-S"]["ap50_std"] == pytest.approx(0.0)
    assert points["own ego"]["ap50_std"] is None and points["own ego"]["method"] == "own ego, mean of 1 seed"
    differences = {line.split(" | ")[0].lstrip("| "): line.split(" | ")[1:]
                   for line in zoo_report.control_differences(found, families["control"]).splitlines()[2:]}
    assert set(differences) == {zoo.revqom_name(s) for s in zoo.SEEDS} | {zoo.own_ego_name(0)}
    assert differences[zoo.revqom_name(2)][0] == zoo.control_name(2)  # each seed against its own control
    assert re.fullmatch(r"-\d+\.\d points \[-\d+\.\d, -\d+\.\d\]", differences[zoo.revqom_name(1)][1])  # below it
    assert differences[zoo.own_ego_name(0)][2] == "-"  # the fakes have no ego-visible subset


def _long_control(seed: int) -> str:
    """The 400-step control a 400-step model of ``seed`` is held against: its own seed's, else seed 0's."""
    return zoo.long_control_name(seed) if seed in zoo.LONG_CONTROL_SEEDS else zoo.LONG_CONTROL


def test_models_fine_tuned_as_long_as_the_baselines_are_paired_with_the_long_control(tmp_path: Path) -> None:
    references = zoo.long_references()
    known = zoo.zoo_by_name()
    assert references[zoo.LONG_CONTROL] == zoo.CONTROL
    for name in ("where2comm", "cobevt_autoencoder_c4"):  # release 3's, from the one-epoch model
        assert name not in references and known[name].init_from == "cobevt_raw"
    assert known[zoo.LONG_OWN_EGO].model_args == {"revqom": {"keep_ego_features": True}}
    for name, control in [(zoo.long_revqom_name(seed), _long_control(seed)) for seed in zoo.SEEDS] + \
            [(zoo.LONG_OWN_EGO, zoo.LONG_CONTROL)]:  # each seed against the control of its own seed
        assert references[name] == control
        assert known[name].steps == known[control].steps == zoo.BASELINE_ADAPTATION_STEPS
        assert known[name].init_from == known[control].init_from == zoo.FINE_TUNE_BASE
    for seed in zoo.LONG_CONTROL_SEEDS[1:]:  # the controls' seeds against the shorter control of the same seed
        assert references[zoo.long_control_name(seed)] == zoo.control_name(seed)
    assert zoo.LONG_CONTROL_SEEDS[0] == 0 and set(zoo.LONG_CONTROL_SEEDS) <= set(zoo.SEEDS)
    # the 800-step models have one control (seed 0), which every seed of that length is held against
    assert references[zoo.best_try_name(1, zoo.LONGER_STEPS)] == zoo.LONGER_CONTROL
    # twice as long: ReVQom-S against the raw control of that length, which is held against the 400-step one
    assert references[zoo.LONGER_REVQOM] == zoo.LONGER_CONTROL and references[zoo.LONGER_CONTROL] == zoo.LONG_CONTROL
    assert known[zoo.LONGER_REVQOM].steps == known[zoo.LONGER_CONTROL].steps == zoo.LONGER_STEPS
    assert references[zoo.LONG_NO_COLLABORATION] == zoo.LONG_CONTROL
    assert known[zoo.LONG_NO_COLLABORATION].stem == known["no_collaboration"].stem
    frames = 40
    _fake_evaluation(tmp_path / zoo.CONTROL, [i % 2 == 0 for i in range(frames)])
    _fake_evaluation(tmp_path / zoo.LONG_CONTROL, [True] * frames)
    _fake_evaluation(tmp_path / zoo.LONG_REVQOM, [True] * frames, codec="revqom")
    rows = {line.split(" | ")[0].lstrip("| "): line.split(" | ")[1:]
            for line in zoo_report.control_differences(zoo_report.load_zoo(tmp_path), [zoo.CONTROL],
                                                       references).splitlines()[2:]}
    assert rows[zoo.LONG_REVQOM][:2] == [zoo.LONG_CONTROL, "+0.0 points [+0.0, +0.0]"]  # equal on every frame
    assert rows[zoo.LONG_CONTROL][0] == zoo.CONTROL  # the long control against the short one: above it
    assert re.fullmatch(r"\+\d+\.\d points \[\+\d+\.\d, \+\d+\.\d\]", rows[zoo.LONG_CONTROL][1])
    without = zoo_report.control_differences(zoo_report.load_zoo(tmp_path), [zoo.CONTROL]).splitlines()[2:]
    assert all(f"| {zoo.CONTROL} |" in line for line in without)  # no references: the first control


def test_the_best_try_is_retrained_with_the_other_seeds_and_twice_as_long(tmp_path: Path) -> None:
    from revqom_plugin.opencood.hypes import load_hypes

    known = zoo.zoo_by_name()
    references = zoo.long_references()
    codec = lambda name: load_hypes(zoo.zoo_hypes(known[name], tmp_path / "data", tmp_path / "runs")[0])[  # noqa: E731
        "model"]["args"]["revqom"]
    assert zoo.best_try_name(0) == zoo.BEST_TRY in zoo.GAP_TRIES
    for seed in zoo.SEEDS[1:]:
        entry = known[zoo.best_try_name(seed)]
        assert (entry.init_from, entry.seed, entry.steps) == (zoo.FINE_TUNE_BASE, seed, zoo.BASELINE_ADAPTATION_STEPS)
        assert codec(entry.name) == codec(zoo.BEST_TRY)
        assert references[entry.name] == _long_control(seed)
    for seed, name in enumerate((zoo.LONGER_BEST_TRY, f"{zoo.LONGER_BEST_TRY}_seed1")):
        longer = known[name]
        assert (longer.seed, longer.steps) == (seed, zoo.LONGER_STEPS) and codec(name) == codec(zoo.BEST_TRY)
        assert references[name] == zoo.LONGER_CONTROL
    assert [e.tag for e in known[f"{zoo.LONGER_BEST_TRY}_seed1"].evaluations] == ["", zoo.BYPASS.tag,
                                                                                 zoo.RAW_MESSAGES.tag]
    assert [e.tag for e in known[zoo.best_try_name(1)].evaluations] == [""]  # 400 steps: plain only
    assert codec(zoo.BEST_TRY)["normalization"] == "batch" and codec(zoo.BEST_TRY)["decoder_kernel_size"] == 3
    assert references[zoo.LONGER_BEST_TRY] == zoo.LONGER_CONTROL
    assert {e.coding for e in known[zoo.LONGER_BEST_TRY].evaluations} == {"fixed", "entropy"}
    for name in (zoo.LONGER_REVQOM, zoo.LONGER_BEST_TRY):  # the 800-step codecs are also measured bypassed
        assert {e.tag: e.bypass_codec for e in known[name].evaluations if e.bypass_codec} == {
            zoo_report.BYPASS_TAG: "all", zoo_report.RAW_MESSAGES_TAG: "collaborators"}
    for role, (name, _, _) in zoo.BEST_TRY_K_SWEEP.items():  # the same codec with a smaller codebook
        changed = {key: value for key, value in codec(name).items() if codec(zoo.BEST_TRY).get(key) != value}
        assert changed == {"codebook_size": int(role[1:])}
        assert (known[name].seed, known[name].steps, references[name]) == (0, zoo.BASELINE_ADAPTATION_STEPS,
                                                                           zoo.LONG_CONTROL)


def test_where2comm_comparison_needs_a_tenth_of_the_bytes_and_a_paired_gain(tmp_path: Path) -> None:
    frames = 60
    for seed in range(3):  # 100 bytes each (the fake's default)
        _fake_evaluation(tmp_path / f"cobevt_revqom_k64_seed{seed}", [i % 4 != 0 for i in range(frames)],
                         codec="revqom")
    w2c = tmp_path / "where2comm"
    _fake_evaluation(w2c, [i % 2 == 0 for i in range(frames)], "where2comm", "thre0.01", comm_thre=0.01,
                     bytes_per_agent_frame=5000.0)
    _fake_evaluation(w2c, [i % 4 == 0 for i in range(frames)], "where2comm", "thre0.3", comm_thre=0.3,
                     bytes_per_agent_frame=800.0)
    text = zoo_report.where2comm_comparison(zoo_report.load_zoo(tmp_path))
    rows = [line for line in text.splitlines() if line.startswith("| 0.")]
    assert [row.split(" | ")[1] for row in rows] == ["800", "5000"]  # the curve by bytes
    assert [row.split(" | ")[-1] for row in rows] == ["0.1250 |", "0.0200 |"]  # ReVQom-S's 100 bytes / its bytes
    assert "best AP@0.5 is 0.500 at threshold 0.01 (5000 bytes)" in text
    assert re.search(r"seed 0: \+\d+\.\d points \[\+", text)  # above it, the whole interval too
    assert "0.0200 of its bytes: met: every seed above it" in text  # 75 % against 50 % on every frame
    for seed in range(2):  # a second recipe: one curve, one verdict per recipe
        _fake_evaluation(tmp_path / f"long_seed{seed}", [i % 4 == 0 for i in range(frames)], codec="revqom")
    both = zoo_report.where2comm_comparison(zoo_report.load_zoo(tmp_path),
                                            {"short": [f"cobevt_revqom_k64_seed{s}" for s in range(3)],
                                             "long": ["long_seed0", "long_seed1"]})
    assert both.count("| 0.01 | 5000 |") == 1 and "ReVQom-S, short, minus that point: seed 0: +" in both
    long = both.split("ReVQom-S, long, minus that point:")[1]
    assert re.match(r" seed 0: -\d+\.\d points .*; seed 1: -", long)
    assert long.rstrip().endswith("With 0.0200 of its bytes: missed: every seed below it, beyond the interval.")

    _fake_evaluation(w2c, [True] * frames, "where2comm", "thre0.001", comm_thre=0.001, bytes_per_agent_frame=500.0)
    assert "missed: ReVQom-S sends 0.20 of the bytes" in zoo_report.where2comm_comparison(zoo_report.load_zoo(tmp_path))
    assert "No Where2comm curve" in zoo_report.where2comm_comparison({})
    _fake_evaluation(w2c, [True] * frames, "where2comm", "thre0.001", comm_thre=0.001, bytes_per_agent_frame=0.0)
    assert "missed: Where2comm's best point sends nothing" in \
        zoo_report.where2comm_comparison(zoo_report.load_zoo(tmp_path))


def test_report_names_evaluations_made_at_another_score_threshold(tmp_path: Path) -> None:
    for name, threshold in (("cobevt_raw", 0.05), ("no_collaboration", 0.05)):
        _fake_evaluation(tmp_path / name, [True, False])
        summary = json.loads((tmp_path / name / "eval_summary.json").read_text())
        (tmp_path / name / "eval_summary.json").write_text(json.dumps({**summary, "score_threshold": threshold}))
    assert zoo_report.score_threshold_line(zoo_report.load_zoo(tmp_path)) == \
        "Every evaluation keeps the boxes above confidence 0.05."
    summary = json.loads((tmp_path / "no_collaboration" / "eval_summary.json").read_text())
    (tmp_path / "no_collaboration" / "eval_summary.json").write_text(json.dumps({**summary, "score_threshold": 0.2}))
    line = zoo_report.score_threshold_line(zoo_report.load_zoo(tmp_path))
    assert "different confidence thresholds" in line and "0.2: no_collaboration" in line


def _verdicts(table: str) -> dict[str, str]:
    """Claim label ("(a)" ...) -> verdict, from a claims table."""
    return {line.split("|")[1].strip()[:3]: line.split("|")[3].strip() for line in table.splitlines()
            if line.startswith("| (")}


def test_zoo_readme_lists_each_model_with_its_interval(tmp_path: Path) -> None:
    entry = zoo.zoo_by_name()["cobevt_raw"]
    folder = tmp_path / entry.name
    folder.mkdir()
    (folder / "eval_summary.json").write_text(json.dumps({"ap50": 0.61, "ap50_ci95": [0.58, 0.64], "ap70": 0.4,
                                                          "bytes_per_agent_frame": 2097152.0}))
    (folder / "recipe.yaml").write_text("train_seconds: 3000.0\n")
    row = next(line for line in zoo.zoo_readme([entry], tmp_path).splitlines() if "`cobevt_raw`" in line)
    assert "| 2097152 | 0.610 [0.580, 0.640] | 0.400 | 50 min |" in row


def test_an_evaluation_at_another_score_threshold_is_redone(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from revqom_plugin.opencood import inference

    entry = zoo.zoo_by_name()["cobevt_raw"]
    data, folder = tmp_path / "data", tmp_path / entry.name
    calls = []

    def fake_evaluate(model_dir: str, **options: object) -> dict:
        calls.append(options["score_threshold"])
        return {"dataset": options["dataset_dir"], "score_threshold": options["score_threshold"]}

    monkeypatch.setattr(inference, "evaluate", fake_evaluate)
    folder.mkdir()
    cached = {"dataset": str(data / "test"), "score_threshold": zoo.EVALUATION_SCORE_THRESHOLD,
              "visibility_subsets_version": VISIBILITY_SUBSETS_VERSION}
    (folder / "eval_summary.json").write_text(json.dumps(cached))
    zoo.evaluate_zoo([entry], data, tmp_path, "cpu", 0)
    assert calls == []  # same data, same threshold, same subsets: the cached summary stands
    (folder / "eval_summary.json").write_text(json.dumps({**cached, "score_threshold": 0.2}))
    zoo.evaluate_zoo([entry], data, tmp_path, "cpu", 0)
    assert calls == [zoo.EVALUATION_SCORE_THRESHOLD]
    old_subsets = {k: v for k, v in cached.items() if k != "visibility_subsets_version"}  # before version 2
    (folder / "eval_summary.json").write_text(json.dumps(old_subsets))
    zoo.evaluate_zoo([entry], data, tmp_path, "cpu", 0)
    assert len(calls) == 2


def test_network_coded_evaluations_are_redone_when_the_network_changes(tmp_path: Path,
                                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    from revqom_plugin.bitstream import save_context_network
    from revqom_plugin.codec.context_network import train_context_network, to_integer_network
    from revqom_plugin.opencood import inference

    entry = replace(zoo.zoo_by_name()[zoo.LEARNED_CODING_MODELS[0]], evaluations=zoo.MAP_FILL_NETWORK[:1])
    data, folder = tmp_path / "data", tmp_path / entry.name
    folder.mkdir()
    path = folder / "context_network.safetensors"
    network, other = (to_integer_network(train_context_network(structured_maps(4), K, steps=2, embed_dim=4,
                                                               hidden_dim=8, seed=seed, progress=False))
                      for seed in (0, 1))
    save_context_network(path, network, bytes(16))
    calls = []
    monkeypatch.setattr(inference, "evaluate", lambda model_dir, **options: calls.append(options["tag"]) or {})
    cached = {"dataset": str(data / "test"), "score_threshold": zoo.EVALUATION_SCORE_THRESHOLD,
              "visibility_subsets_version": VISIBILITY_SUBSETS_VERSION, "context_network": str(path),
              "context_network_digest": network.digest.hex()}
    (folder / f"eval_summary_{zoo.MAP_FILL_NETWORK[0].tag}.json").write_text(json.dumps(cached))
    zoo.evaluate_zoo([entry], data, tmp_path, "cpu", 0)
    assert calls == []  # made with the network on disk: it stands
    save_context_network(path, other, bytes(16))  # the network was trained again
    zoo.evaluate_zoo([entry], data, tmp_path, "cpu", 0)
    assert calls == [zoo.MAP_FILL_NETWORK[0].tag]


def test_a_learned_coding_of_another_recipe_is_measured_again_with_a_new_network() -> None:
    from revqom_plugin.experiments import learned_coding

    defaults = learned_coding.parse_args(["model_dir"])
    summary = {"train_frames": defaults.train_frames,
               "network": {"steps_per_stage": defaults.steps, "seed": defaults.seed, "embed_dim": defaults.embed_dim,
                           "hidden_dim": defaults.hidden_dim, "above_window": list(defaults.above_window)}}
    assert learned_coding.made_by_the_default_recipe(summary)
    assert defaults.above_window == [4, 9]
    release_23 = {"train_frames": 200, "network": {"steps_per_stage": 600, "seed": 0, "embed_dim": 16,
                                                   "hidden_dim": 64}}  # no window recorded: 2 x 5
    assert not learned_coding.made_by_the_default_recipe(release_23)
    for key, value in (("steps_per_stage", 1), ("above_window", [2, 5]), ("hidden_dim", 8)):
        assert not learned_coding.made_by_the_default_recipe({**summary, "network": {**summary["network"], key: value}})


@pytest.mark.parametrize("path", sorted(REPOSITORY_ZOO.glob("*/context_network.safetensors")),
                         ids=lambda p: p.parent.name)
def test_every_published_context_network_loads_and_codes_its_model_s_codes_losslessly(path: Path) -> None:
    """Against its model's codebooks (the fingerprint in its file must be theirs), with the
    window its learned_coding.json records (2 x 5 before release 24)."""
    from revqom_plugin.bitstream import codebook_fingerprint, decode_indices_network, encode_indices_network, \
        load_context_network
    from revqom_plugin.opencood.checkpoint import read_state_dict

    state = read_state_dict(str(next(path.parent.glob("net_epoch*.pth"))))
    codebooks = next(value for key, value in state.items() if key.endswith("quantizer.codebooks"))
    network, _ = load_context_network(path, codebook_fingerprint(codebooks.numpy()))
    recorded = json.loads((path.parent / "learned_coding.json").read_text())["network"]
    assert list(network.above_window) == recorded.get("above_window", [2, 5])
    codes = np.random.default_rng(0).integers(0, network.codebook_size, (network.num_stages, 8, 8))
    payload = encode_indices_network(codes, network)
    assert np.array_equal(decode_indices_network(payload, network, network.num_stages, 8, 8), codes)


def test_publish_copies_a_finished_run_and_refuses_an_unfinished_one(tmp_path: Path) -> None:
    entry = zoo.zoo_by_name()["cobevt_raw"]
    runs, target, data = tmp_path / "runs", tmp_path / "zoo", tmp_path / "data"
    _fake_evaluation(runs / entry.name, [True, False])
    data.mkdir()
    with pytest.raises(zoo.UsageError, match="not trained"):  # no zoo_run.json: training never finished
        zoo.publish([entry], data, runs, target)
    _fake_finished_run(runs / entry.name, epochs=2, seconds=60.0)
    (runs / entry.name / "eval_frames.json.gz").write_bytes(b"today's matches")  # beside an earlier plain .json
    (data / "data_protocol.yaml").write_text("seed: 1\n")
    for name in zoo.LEARNED_CODING_FILES:
        (runs / entry.name / name).write_text(name)
    zoo.publish([entry], data, runs, target)
    published = target / entry.name
    assert all((published / name).read_text() == name for name in zoo.LEARNED_CODING_FILES)
    assert (published / "net_epoch2.pth").read_bytes() == b"weights"
    assert (published / "eval_frames.json.gz").read_bytes() == b"today's matches"
    assert not (published / "eval_frames.json").exists()  # the record the report would not read stays behind
    assert (published / "data_protocol.yaml").read_text() == "seed: 1\n"
    (runs / entry.name / "data_protocol.yaml").write_text("seed: 0\n")  # a run folder refilled from zoo/
    zoo.publish([entry], data, runs, target)
    assert (published / "data_protocol.yaml").read_text() == "seed: 0\n"
    assert "data/synthetic_zoo/train" in (published / "config.yaml").read_text()
    assert "--epochs 2" in (published / "recipe.yaml").read_text()
    assert not (runs / "hypes").exists()  # publishing writes nothing into the runs
    assert f"`{entry.name}`" in (target / "README.md").read_text()
    other = zoo.zoo_by_name()["no_collaboration"]
    _fake_evaluation(runs / other.name, [True])
    _fake_finished_run(runs / other.name, epochs=1, seconds=6.0)
    zoo.publish([other], data, runs, target)  # a subset: the README still lists what was published before
    readme = (target / "README.md").read_text()
    assert f"`{entry.name}`" in readme and f"`{other.name}`" in readme


def test_the_repository_publishes_a_zoo() -> None:
    assert PUBLISHED, f"no published models under {REPOSITORY_ZOO}"
    assert REPOSITORY_ZOO.joinpath("cobevt_raw") in PUBLISHED
    for folder in PUBLISHED:
        checkpoints = list(folder.glob("net_epoch*.pth"))
        assert len(checkpoints) == 1 and checkpoints[0].stat().st_size < 13 * 2**20, folder
        assert (folder / "config.yaml").is_file() and (folder / "eval_summary.json").is_file() or \
            list(folder.glob("eval_summary_*.json")), folder


def test_every_published_model_was_made_by_its_current_recipe() -> None:
    """A recipe changed in zoo.py without retraining would publish a model its recipe.yaml misdescribes."""
    from revqom_plugin.formats.yaml_files import load_yaml_file

    known = zoo.zoo_by_name()
    for folder in PUBLISHED:
        entry, made = known[folder.name], load_yaml_file(folder / "recipe.yaml")
        expected = zoo.recipe(entry, made["epochs"], folder)
        for key in ("hypes", "model_args", "init_from", "steps_per_epoch", "seed", "command"):
            assert made[key] == expected[key], (folder.name, key)
        # release 3's recipes predate the lr keys: their models ran at the hypes' constant rate
        assert made.get("lr", expected["lr"]) == expected["lr"], folder.name
        assert made.get("lr_scheduler") == expected["lr_scheduler"], folder.name


@pytest.mark.parametrize("folder", PUBLISHED, ids=[p.name for p in PUBLISHED])
def test_every_published_checkpoint_loads_strictly_and_evaluates(folder: Path, opv2v_root: Path,
                                                                 tmp_path: Path) -> None:
    from revqom_plugin.opencood import inference

    model_dir = tmp_path / folder.name  # evaluations write into the model folder: not into the zoo
    model_dir.mkdir()
    for path in [folder / "config.yaml", *folder.glob("net_epoch*.pth")]:
        shutil.copy2(path, model_dir / path.name)
    summary = inference.evaluate(str(model_dir), dataset_dir=str(opv2v_root / "validate"), max_frames=1,
                                 num_workers=0, device_name="cpu", bootstrap=0)
    assert summary["num_frames"] == 1 and summary["checkpoint"].startswith("net_epoch")
    published = json.loads(next(iter(sorted(folder.glob("eval_summary*.json")))).read_text())
    assert summary["codec"] == published["codec"]
    if summary["codec"] == "revqom":  # the same message size as on the zoo's test split
        assert summary["bytes_per_agent_frame"] == published["bytes_per_agent_frame"]


def test_a_change_over_seeds_is_held_against_revqom_s_of_the_same_seed(tmp_path: Path) -> None:
    frames = 40
    reference = [zoo.long_revqom_name(seed) for seed in zoo.SEEDS]
    changed = [zoo.best_try_name(seed) for seed in zoo.SEEDS]
    for name in reference:
        _fake_evaluation(tmp_path / name, [i % 2 == 0 for i in range(frames)], codec="revqom", ego_visible=True)
    for name in changed[:2]:  # seed 2 not trained: no row
        _fake_evaluation(tmp_path / name, [True] * frames, codec="revqom", ego_visible=True)
    found = zoo_report.load_zoo(tmp_path)
    plain = zoo_report.plain_evaluations(found)
    gain = zoo_report.paired(plain[changed[0]], plain[reference[0]])
    assert gain[1] > 0
    table = zoo_report.matched_seeds_table(found, changed, reference)
    rows = [line.split(" | ") for line in table.splitlines() if re.match(r"\| \d ", line)]
    assert [row[0] for row in rows] == ["| 0", "| 1"] and all(row[2] == "0.500" for row in rows)
    assert all(row[3] == row[4] == row[5] == row[6].rstrip(" |") == zoo_report._difference(gain) for row in rows)
    assert f"Mean difference over 2 seeds: {gain[0] * 100:+.1f} points; better on every seed." in table
    _fake_evaluation(tmp_path / changed[1], [i % 2 == 0 for i in range(frames)], codec="revqom", ego_visible=True)
    table = zoo_report.matched_seeds_table(zoo_report.load_zoo(tmp_path), changed, reference)
    assert "| 1 | " in table and "+0.0 points [+0.0, +0.0]" in table  # seed 1 now equals its reference
    assert f"{gain[0] * 50:+.1f} points; not separable on every seed." in table
    assert "No seed" in zoo_report.matched_seeds_table(zoo_report.load_zoo(tmp_path), changed[2:], reference[2:])
    _fake_evaluation(tmp_path / changed[1], [True] * frames, codec="revqom", ego_visible=True, ious=("0.5",))
    table = zoo_report.matched_seeds_table(zoo_report.load_zoo(tmp_path), changed, reference)
    assert [line.rsplit(" | ", 1)[1] for line in table.splitlines() if line.startswith("| 1 ")] == ["- |"]


def test_the_autoencoder_and_k4_of_the_best_codec_start_from_the_base_like_revqom_s(tmp_path: Path) -> None:
    from revqom_plugin.opencood.hypes import load_hypes

    known = zoo.zoo_by_name()
    references = zoo.long_references()
    hypes = lambda name: load_hypes(zoo.zoo_hypes(known[name], tmp_path / "data", tmp_path / "runs")[0])  # noqa: E731
    revqom_s = known[zoo.LONG_REVQOM]
    for n, name in zoo.AUTOENCODER_FROM_BASE.items():
        entry = known[name]
        assert (entry.init_from, entry.steps, entry.seed, entry.lr, entry.schedule) == (
            revqom_s.init_from, revqom_s.steps, revqom_s.seed, revqom_s.lr, revqom_s.schedule)
        assert hypes(name)["model"]["args"]["compression"] == n and "revqom" not in hypes(name)["model"]["args"]
        assert references[name] == zoo.LONG_CONTROL
    for n in zoo.AUTOENCODER_SEEDED:
        for seed in zoo.AUTOENCODER_SEEDS:  # the same recipe with another seed
            entry = known[zoo.autoencoder_name(n, seed)]
            assert (entry.seed, hypes(entry.name)["model"]["args"]["compression"]) == (seed, n)
            assert entry.name == zoo.AUTOENCODER_FROM_BASE[n] or entry.name.endswith(f"_seed{seed}")
            assert references[entry.name] == _long_control(seed)
    k4 = zoo.BEST_TRY_K_SWEEP["k4"][0]
    for seed in zoo.BEST_TRY_K4_SEEDS:
        name = zoo.best_try_k4_name(seed)
        assert (known[name].seed, known[name].steps, references[name]) == (seed, zoo.BASELINE_ADAPTATION_STEPS,
                                                                           _long_control(seed))
        assert hypes(name)["model"]["args"]["revqom"] == hypes(k4)["model"]["args"]["revqom"]
    assert zoo.best_try_k4_name(0) == k4


def test_claim_c_over_seeds_needs_every_seed_within_8_points(tmp_path: Path) -> None:
    frames = 60
    _fake_evaluation(tmp_path / zoo.LONG_CONTROL, [True] * frames)
    names = [zoo.best_try_k4_name(seed) for seed in zoo.SEEDS]
    for name in names:  # as good as the control on every frame
        _fake_evaluation(tmp_path / name, [True] * frames, codec="revqom")
    recipe = zoo_report.Recipe([], [zoo.LONG_CONTROL], k4=names[0], k4_seeds=names)
    row = lambda: next(line for line in zoo_report.claims_table(  # noqa: E731
        zoo_report.load_zoo(tmp_path), [zoo.LONG_CONTROL], {"best": recipe}).splitlines() if line.startswith("| (c)"))
    assert row().endswith("| confirmed |") and f"K=4 seed 2 - {zoo.LONG_CONTROL}: +0.0 points" in row()
    assert "mean +0.0 points, seed std 0.0 points" in row()
    _fake_evaluation(tmp_path / names[1], [i % 2 == 0 for i in range(frames)], codec="revqom")  # 50 points below
    plain = zoo_report.plain_evaluations(zoo_report.load_zoo(tmp_path))
    loss = zoo_report.paired(plain[names[1]], plain[zoo.LONG_CONTROL])[0]
    assert loss < -zoo_report.LOW_RATE_TOLERANCE
    assert row().endswith("| not separable |") and f"mean {loss * 100 / 3:+.1f} points" in row()
    for name in names:
        _fake_evaluation(tmp_path / name, [i % 2 == 0 for i in range(frames)], codec="revqom")
    assert row().endswith("| refuted |")
    one_seed = zoo_report.Recipe([], [zoo.LONG_CONTROL], k4=names[0])
    table = zoo_report.claims_table(zoo_report.load_zoo(tmp_path), [zoo.LONG_CONTROL], {"best": one_seed})
    assert f"K=4 - {zoo.LONG_CONTROL}: {loss * 100:+.1f} points" in table and "seed std" not in table.split("| (c)")[1]
    # with a control per seed, seed i is held against its own (seed 2's missing: seed 0's stands in)
    seed_controls = [zoo.long_control_name(seed) for seed in zoo.SEEDS]
    _fake_evaluation(tmp_path / seed_controls[1], [i % 2 == 0 for i in range(frames)])
    per_seed = zoo_report.Recipe([], seed_controls, k4=names[0], k4_seeds=names)
    row = next(line for line in zoo_report.claims_table(zoo_report.load_zoo(tmp_path), [zoo.LONG_CONTROL],
                                                        {"best": per_seed}).splitlines() if line.startswith("| (c)"))
    assert f"K=4 seed 1 - {seed_controls[1]}: +0.0 points" in row  # as bad as its own control on every frame
    assert f"K=4 seed 2 - {zoo.LONG_CONTROL}: {loss * 100:+.1f} points" in row


def test_plot_joins_the_autoencoder_from_the_base_apart_from_release_3_s(tmp_path: Path) -> None:
    old = ["cobevt_autoencoder_c4", "cobevt_autoencoder_c32"]
    new = list(zoo.AUTOENCODER_FROM_BASE.values())
    for name in old + new:
        _fake_evaluation(tmp_path / name, [True] * 10, codec="autoencoder", model=name)
    found = zoo_report.plot_points(zoo_report.load_zoo(tmp_path), {}, {}, {}, {"from the base": new})
    lines = {p["model"]: p.get("family") or p["codec"] for p in found}  # how the plot joins points
    assert {lines[name] for name in new} == {"from the base"}
    assert {lines[name] for name in old} == {"autoencoder"}


def test_v2xvit_is_made_as_cobevt_is_and_its_revqom_s_is_paired_with_its_own_control(tmp_path: Path) -> None:
    from revqom_plugin.opencood.hypes import load_hypes

    known = zoo.zoo_by_name()
    hypes = lambda name: load_hypes(zoo.zoo_hypes(known[name], tmp_path / "data", tmp_path / "runs")[0])  # noqa: E731
    steps = lambda entry: (entry.init_from is None, entry.epochs, entry.steps, entry.lr, entry.schedule)  # noqa: E731
    assert known[zoo.V2XVIT_BASE].init_from == zoo.V2XVIT_RAW
    for name, cobevt in ((zoo.V2XVIT_CONTROL, zoo.LONG_CONTROL), (zoo.V2XVIT_REVQOM, zoo.LONG_REVQOM)):
        entry, reference = known[name], known[cobevt]
        assert (entry.init_from, entry.seed) == (zoo.V2XVIT_BASE, 0)
        assert (entry.steps, entry.lr, entry.schedule) == (reference.steps, reference.lr, reference.schedule)
        assert hypes(name)["model"]["core_method"] == "point_pillar_transformer"
        assert hypes(name)["model"]["args"].get("revqom") == hypes(cobevt)["model"]["args"].get("revqom")
    references = zoo.long_references()
    assert references[zoo.V2XVIT_REVQOM] == zoo.V2XVIT_CONTROL
    for name, cobevt in zoo.V2XVIT_COUNTERPARTS.items():  # raw V2X-ViT against CoBEVT trained the same way
        assert references[name] == cobevt and steps(known[name]) == steps(known[cobevt])
    assert {e.tag for e in known[zoo.V2XVIT_REVQOM].evaluations} == {"", "entropy"}
    best = known[zoo.V2XVIT_BEST_TRY]  # the best codec's change, on V2X-ViT's ReVQom-S
    assert steps(best) == steps(known[zoo.V2XVIT_REVQOM]) and best.init_from == zoo.V2XVIT_BASE
    assert references[best.name] == zoo.V2XVIT_CONTROL
    assert hypes(best.name)["model"]["args"]["revqom"] == hypes(zoo.BEST_TRY)["model"]["args"]["revqom"]


def test_where2comm_is_made_as_cobevt_is_and_its_curve_is_paired_with_the_control_trained_as_long(
        tmp_path: Path) -> None:
    from revqom_plugin.opencood.hypes import load_hypes

    known = zoo.zoo_by_name()
    hypes = lambda name: load_hypes(zoo.zoo_hypes(known[name], tmp_path / "data", tmp_path / "runs")[0])  # noqa: E731
    training = lambda name: {key: hypes(name)[key] for key in ("optimizer", "lr_scheduler")}  # noqa: E731
    references = zoo.long_references()
    for name, cobevt in zoo.WHERE2COMM_COUNTERPARTS.items():  # the same steps, optimizer and schedule
        entry, reference = known[name], known[cobevt]
        assert (entry.epochs, entry.steps, entry.seed) == (reference.epochs, reference.steps, reference.seed)
        assert training(name) == training(cobevt), name
        assert entry.init_from == (None if reference.init_from is None else {
            v: k for k, v in zoo.WHERE2COMM_COUNTERPARTS.items()}.get(reference.init_from, "?"))
        assert hypes(name)["model"]["core_method"] == "point_pillar_where2comm"
        assert references[name] == cobevt
    thresholds = [e.comm_thre for e in known[zoo.WHERE2COMM_LONG].evaluations]  # release 3's and more
    assert set(zoo.WHERE2COMM_THRESHOLDS) < set(thresholds) and thresholds == sorted(thresholds)
    assert {e.tag for e in known[zoo.WHERE2COMM_LONG].evaluations} == {f"thre{t:g}" for t in thresholds}


def test_a_where2comm_curve_is_paired_with_its_reference_and_held_against_revqom_s_at_equal_bytes(
        tmp_path: Path) -> None:
    frames = 60
    for seed in range(2):  # 100 bytes each (the fake's default)
        _fake_evaluation(tmp_path / f"cobevt_revqom_k64_seed{seed}", [i % 4 != 0 for i in range(frames)],
                         codec="revqom")
    _fake_evaluation(tmp_path / "control", [True] * frames)
    w2c = tmp_path / "w2c"
    for threshold, bytes_, every in ((0.01, 5000.0, 1), (0.1, 90.0, 3), (0.3, 0.0, 2)):
        _fake_evaluation(w2c, [i % every == 0 for i in range(frames)], "where2comm", f"thre{threshold:g}",
                         comm_thre=threshold, bytes_per_agent_frame=bytes_)
    zoo_dir = zoo_report.load_zoo(tmp_path)
    recipes = {"s": ["cobevt_revqom_k64_seed0", "cobevt_revqom_k64_seed1"]}
    text = zoo_report.where2comm_comparison(zoo_dir, recipes, "w2c", "control")
    rows = {line.split(" | ")[0]: line for line in text.splitlines() if line.startswith("| 0.")}
    assert rows["| 0.01"].endswith("| +0.0 points [+0.0, +0.0] |")  # every frame found, as the control
    assert re.search(r"\| -\d+\.\d points \[-\d+\.\d, -\d+\.\d\] \|$", rows["| 0.3"])  # half the frames: below
    # at most 100 bytes: 0.3 (0 bytes, every 2nd frame) beats 0.1 (90 bytes, every 3rd)
    assert "At equal bytes (at most ReVQom-S's 100) Where2comm's best is 0.500 at threshold 0.3 (0 bytes)" in text
    assert text.rstrip().endswith(": met: every seed above it, beyond the interval.")
    assert "best AP@0.5 is 1.000 at threshold 0.01 (5000 bytes)" in text
    assert rows["| 0.01"].split(" | ")[3] == "0.0200"  # ReVQom-S's 100 bytes / its 5000
    assert "control |" not in zoo_report.where2comm_comparison(zoo_dir, recipes, "w2c").splitlines()[0]
    assert "No Where2comm curve (elsewhere)" in zoo_report.where2comm_comparison(zoo_dir, recipes, "elsewhere")
    points = zoo_report.plot_points(zoo_dir, {}, {}, {}, {"W": ["w2c"]})  # its thresholds: one curve of their own
    assert sorted(p["comm_thre"] for p in points if p.get("family") == "W") == [0.01, 0.1, 0.3]
    assert not [p for p in zoo_report.plot_points(zoo_dir, {}, {}, {}, left_off=["w2c"]) if p.get("comm_thre")]
    assert set(zoo.WHERE2COMM_OFF_PLOT) == {"where2comm", zoo.WHERE2COMM_RAW, zoo.WHERE2COMM_BASE}


def test_bypass_table_pairs_the_bypassed_model_with_itself_and_its_control(tmp_path: Path) -> None:
    frames = 40
    name, control = "cobevt_revqom_k64_800steps", "cobevt_raw_800steps"
    _fake_evaluation(tmp_path / control, [True] * frames, ego_visible=True, ap50_collab_only=1.0)
    _fake_evaluation(tmp_path / name, [i % 2 == 0 for i in range(frames)], codec="revqom", ego_visible=True,
                     ap50_collab_only=0.5)
    assert "No model evaluated" in zoo_report.bypass_table(zoo_report.load_zoo(tmp_path), {name: control})
    _fake_evaluation(tmp_path / name, [i % 4 != 0 for i in range(frames)], codec="revqom", tag=zoo_report.BYPASS_TAG,
                     ego_visible=True, ap50_collab_only=0.75, codec_bypassed="all")
    found = zoo_report.load_zoo(tmp_path)
    rows = [line.split(" | ") for line in zoo_report.bypass_table(found, {name: control}).splitlines()[2:]]
    assert [row[2] for row in rows] == ["all", "ego_visible", "collab_only"]
    collab = rows[2]
    assert collab[0] == f"| {name}" and collab[1] == control and collab[3:5] == ["0.500", "0.750"]
    plain = found[name][""]
    bypassed = found[name][zoo_report.BYPASS_TAG]
    assert collab[5] == zoo_report._difference(zoo_report.paired(bypassed, plain, "collab_only"))
    control_plain = found[control][""]
    assert collab[6] == zoo_report._difference(zoo_report.paired(plain, control_plain, "collab_only"))
    assert collab[7].rstrip(" |") == zoo_report._difference(zoo_report.paired(bypassed, control_plain, "collab_only"))
    assert collab[5].startswith("+") and collab[6].startswith("-") and collab[7].startswith("-")
    assert "No model evaluated" in zoo_report.bypass_table(found, {})  # no control: no row
    assert "No model evaluated" in zoo_report.bypass_table(found, {name: control}, zoo_report.RAW_MESSAGES_TAG)
    _fake_evaluation(tmp_path / name, [True] * frames, codec="revqom", tag=zoo_report.RAW_MESSAGES_TAG,
                     ego_visible=True, ap50_collab_only=1.0, codec_bypassed="collaborators")
    found = zoo_report.load_zoo(tmp_path)
    messages = zoo_report.bypass_table(found, {name: control}, zoo_report.RAW_MESSAGES_TAG).splitlines()[4]
    assert messages.split(" | ")[4] == "1.000" and messages.endswith("+0.0 points [+0.0, +0.0] |")  # = control
    points = zoo_report.plot_points(found, {}, {}, {})
    assert len(points) == 2 and not any(p.get("codec_bypassed") for p in points)  # raw features are no codec rate


def test_budget_table_pairs_each_budget_with_the_whole_map_and_the_plot_draws_one_curve(tmp_path: Path) -> None:
    frames, name = 40, zoo.BEST_TRY
    budgets = {e.tag: e for e in zoo.zoo_by_name()[name].evaluations if e.max_bytes is not None}
    assert set(budgets) == {e.tag for e in (*zoo.BUDGET_EVALUATIONS, *zoo.STAGES_FILL, *zoo.BUNDLED_CONTEXT_STAGES_FILL)}
    coded = budgets.pop(f"budget2048_stages_context_bundle{zoo.BUNDLE_BYTES}")
    assert (coded.link().coding, coded.link().fill, coded.link().bundle_bytes, coded.table_frames) == \
        ("context", "stages", zoo.BUNDLE_BYTES, zoo.ENTROPY_TABLE_FRAMES)
    assert not zoo_report.on_budget_curve({"link": zoo.budget_evaluation(2048, coding="context").link().to_dict(),
                                           "bytes_per_agent_frame": 2040.0}, zoo.DEFAULT_BUDGET_LINK)  # coded: not on it
    assert zoo_report.what_is_sent({"link": coded.link().to_dict()}) == \
        "2048 B budget, 8x8 tiles, context-coded in bundles of <= 1400 B, stage 0 of every tile first, by feature content"
    assert zoo_report.what_is_sent({"link": zoo.CONTEXT_STAGES_FILL[1].link().to_dict()}) == \
        "2048 B budget, 8x8 tiles, context-coded, stage 0 of every tile first, by feature content"
    budgets = {tag: e for tag, e in budgets.items() if e.fill == "tiles"}
    assert set(budgets) == {f"budget{b}" for b in zoo.BUDGETS}
    assert all(e.link().tiled and (e.link().fill, e.link().priority, e.link().tile_size) == ("tiles", "features", 8)
               for e in budgets.values())
    large = zoo.budget_evaluation(2048, tile_size=16)
    assert (large.tag, large.link().tile_size, large.link().fill) == ("budget2048_tile16", 16, "tiles")
    assert not zoo_report.on_budget_curve({"link": large.link().to_dict(), "bytes_per_agent_frame": 1866.0},
                                          zoo.DEFAULT_BUDGET_LINK)  # another tile size: not on the 8x8 curve
    assert zoo_report.on_budget_curve({"link": budgets["budget2048"].link().to_dict(), "bytes_per_agent_frame": 2042.0},
                                      zoo.DEFAULT_BUDGET_LINK)
    assert "No model evaluated under a byte budget" in zoo_report.budget_table(zoo_report.load_zoo(tmp_path))
    _fake_evaluation(tmp_path / name, [True] * frames, codec="revqom", bytes_per_agent_frame=9254.0,
                     n_q=3, K=64, ap50_collab_only=1.0)
    for tag, evaluation, hits in (("budget2048", budgets["budget2048"], 30), ("budget4096", budgets["budget4096"], 36)):
        _fake_evaluation(tmp_path / name, [i < hits for i in range(frames)], codec="revqom", tag=tag, n_q=3, K=64,
                         bytes_per_agent_frame=float(evaluation.max_bytes - 10), arrived_pixel_fraction=0.25,
                         link=evaluation.link().to_dict())
    stages = zoo.ZooEvaluation("stages1", num_stages=1)
    _fake_evaluation(tmp_path / name, [True] * frames, codec="revqom", tag="stages1", n_q=3, K=64,
                     bytes_per_agent_frame=3126.0, link=stages.link().to_dict())
    found = zoo_report.load_zoo(tmp_path)
    rows = [line.split(" | ") for line in zoo_report.budget_table(found).splitlines()[2:]]
    assert [row[2] for row in rows] == ["9254", "4086", "3126", "2038"]  # the whole map first, then by bytes
    assert rows[0][1] == "whole map, every stage" and rows[2][1] == "whole map, stages 1-1 of 3"
    prefix = zoo.CONTEXT_PREFIXES[1]
    assert (prefix.tag, prefix.link().num_stages, prefix.link().coding) == ("stages2_context", 2, "context")
    assert zoo_report.what_is_sent({"link": prefix.link().to_dict(), "n_q": 3}) == \
        "whole map, stages 1-2 of 3, context-coded"
    assert rows[1][1] == "4096 B budget, 8x8 tiles, whole tiles in turn, by feature content"
    assert rows[3][4] == "25 %" and rows[0][4] == "100 %"
    budget = found[name]["budget2048"]
    assert rows[3][8] == zoo_report._difference(zoo_report.paired(budget, found[name][""]))
    assert rows[3][8].startswith("-25.0 points")
    for threshold, sent, hits in ((0.2, 5603.0, 20), (0.25, 1073.0, 10), (0.03, 305086.0, 39)):
        _fake_evaluation(tmp_path / "where2comm_long", [i < hits for i in range(frames)], codec="where2comm",
                         tag=f"thre{threshold:g}", comm_thre=threshold, bytes_per_agent_frame=sent)
    found = zoo_report.load_zoo(tmp_path)
    rows = [line.split(" | ") for line in zoo_report.budget_table(found, "where2comm_long").splitlines()[2:]
            if line.startswith(f"| {name}")]
    cheapest = {row[2]: row[10] for row in rows}  # Where2comm's best point within each row's bytes
    assert cheapest == {"9254": "0.500 at threshold 0.2 (5603 bytes)", "4086": "0.250 at threshold 0.25 (1073 bytes)",
                        "3126": "0.250 at threshold 0.25 (1073 bytes)", "2038": "0.250 at threshold 0.25 (1073 bytes)"}
    assert rows[3][11].rstrip(" |") == zoo_report._difference(
        zoo_report.paired(found[name]["budget2048"], found["where2comm_long"]["thre0.25"]))
    tried = zoo_report.Recipe([zoo.LONG_REVQOM], [zoo.LONG_CONTROL], tries=(name,))  # as the zoo's recipes hold it
    assert not [p for p in zoo_report.plot_points(found, {}, {name: [name]}, {"400 steps": tried})
                if p.get("max_bytes") or (p.get("link") or {}).get("max_bytes")]  # no curve link: no budget drawn
    points = zoo_report.plot_points(found, {}, {name: [name]}, {"400 steps": tried},
                                    budget_curve_links=[zoo.DEFAULT_BUDGET_LINK])
    curve = [p for p in points if p.get("family") == f"{name}, under a byte budget"]
    assert sorted(p["bytes_per_agent_frame"] for p in curve) == [2038.0, 4086.0, 9254.0]  # the stage prefix is not
    assert not any(p.get("tag") == "stages1" or (p.get("link") or {}).get("num_stages") for p in points)
    assert sorted(point_label(p) for p in curve) == ["ReVQom K=64, n_q=3", "ReVQom K=64, n_q=3, 2048 B budget",
                                                     "ReVQom K=64, n_q=3, 4096 B budget"]


def test_budget_seeds_table_pairs_each_seed_with_its_own_whole_map_and_holds_the_fills_against_each_other(
        tmp_path: Path) -> None:
    frames = 40
    seeds = [zoo.seeded_name(zoo.SECOND_STAGES[zoo.FROZEN_NETWORK_BEST_TRY], seed) for seed in (0, 1)]
    tiles, stages = zoo.budget_evaluation(2048), zoo.budget_evaluation(2048, fill="stages")
    assert stages in zoo.STAGES_FILL
    assert "Fewer than two seeds" in zoo_report.budget_seeds_table(zoo_report.load_zoo(tmp_path), seeds)
    for name, tile_hits, stage_hits in ((seeds[0], 24, 36), (seeds[1], 20, 32)):
        _fake_evaluation(tmp_path / name, [True] * frames, codec="revqom", bytes_per_agent_frame=9254.0, n_q=3, K=64)
        for evaluation, hits in ((tiles, tile_hits), (stages, stage_hits)):
            _fake_evaluation(tmp_path / name, [i < hits for i in range(frames)], codec="revqom", tag=evaluation.tag,
                             n_q=3, K=64, bytes_per_agent_frame=2040.0, link=evaluation.link().to_dict())
    _fake_evaluation(tmp_path / seeds[0], [True] * frames, codec="revqom", tag=zoo.NOTHING_SENT.tag, n_q=3, K=64,
                     bytes_per_agent_frame=0.0, link=zoo.NOTHING_SENT.link().to_dict())  # one seed only: no row
    found = zoo_report.load_zoo(tmp_path)
    table = zoo_report.budget_seeds_table(found, seeds, [(stages.tag, tiles.tag)])
    rows = [line.split(" | ") for line in table.splitlines() if line.startswith("| 2048 B")]
    assert [row[0] for row in rows] == ["| 2048 B budget, 8x8 tiles, whole tiles in turn, by feature content",
                                        "| 2048 B budget, 8x8 tiles, stage 0 of every tile first, by feature content"]
    whole_tiles = rows[0]
    assert whole_tiles[1:3] == ["2", "2040"]
    assert whole_tiles[3] == "0.550 +- 0.071"  # AP@0.5 0.6 and 0.5
    by_seed = [zoo_report.paired(found[name][tiles.tag], found[name][""]) for name in seeds]
    assert whole_tiles[4] == zoo_report._by_seed(by_seed)
    assert whole_tiles[5].rstrip(" |") == "mean -45.0 points, seed std 7.1 points"
    fills = [line.split(" | ") for line in table.splitlines() if line.startswith("| 0.")]
    assert [row[0] for row in fills] == ["| 0.5", "| 0.7"]
    stages_over_tiles = [zoo_report.paired(found[name][stages.tag], found[name][tiles.tag]) for name in seeds]
    assert fills[0][1] == zoo_report._by_seed(stages_over_tiles)
    assert [d[0] for d in stages_over_tiles] == pytest.approx([0.3, 0.3])
    assert fills[0][3].rstrip(" |") == "higher on every seed"  # 12 more frames hit on each seed, none fewer


def test_a_seed_family_draws_one_budget_curve_of_its_means(tmp_path: Path) -> None:
    frames = 40
    seeds = [f"two_stage_seed{seed}" for seed in range(3)]
    budgets = {b: zoo.budget_evaluation(b) for b in (4096, 2048)}
    for seed, name in enumerate(seeds):
        _fake_evaluation(tmp_path / name, [i < 36 - seed for i in range(frames)], codec="revqom", n_q=3, K=64,
                         bytes_per_agent_frame=9254.0)
        for max_bytes, evaluation in budgets.items():
            if seed == 2 and max_bytes == 2048:
                continue  # seed 2 lacks one budget: that budget's point is left off, the others keep three seeds
            _fake_evaluation(tmp_path / name, [i < max_bytes // 128 - seed for i in range(frames)], codec="revqom",
                             tag=evaluation.tag, n_q=3, K=64, bytes_per_agent_frame=float(max_bytes - 12),
                             link=evaluation.link().to_dict())
    other_tiles = zoo.budget_evaluation(2048, tile_size=16)
    _fake_evaluation(tmp_path / seeds[0], [True] * frames, codec="revqom", tag=other_tiles.tag, n_q=3, K=64,
                     bytes_per_agent_frame=1866.0, link=other_tiles.link().to_dict())
    found = zoo_report.load_zoo(tmp_path)
    points = zoo_report.plot_points(found, {}, {"two-stage": seeds}, {}, budget_curve_links=[zoo.DEFAULT_BUDGET_LINK])
    curve = [p for p in points if p["family"] == "two-stage, under a byte budget"]
    assert [p["bytes_per_agent_frame"] for p in curve] == [9254.0, 4084.0]  # 2 kB: not on every seed; 16x16: off
    assert curve[0]["ap50"] == pytest.approx((36 + 35 + 34) / 3 / frames)
    assert curve[1]["ap50"] == pytest.approx((32 + 31 + 30) / 3 / frames)
    assert curve[1]["ap50_std"] == pytest.approx(1 / frames)
    assert curve[1]["method"] == "two-stage, under a byte budget, mean of 3 seeds +- 1 std"
    assert [p["family"] for p in points].count("two-stage") == 1  # the family's own point, once
    assert not zoo_report.budget_curve_points(found, ["missing"], "none", zoo.DEFAULT_BUDGET_LINK)
    bundled = zoo.BUNDLED_CONTEXT_STAGES_FILL[0]
    assert all(bundled.link().to_dict()[k] == v for k, v in zoo.PLOTTED_BUDGET_LINK.items())
    for seed, name in enumerate(seeds):  # the plotted link: the bundled, context-coded stages fill
        _fake_evaluation(tmp_path / name, [i < 38 - seed for i in range(frames)], codec="revqom", tag=bundled.tag,
                         n_q=3, K=64, bytes_per_agent_frame=4090.0, link=bundled.link().to_dict())
    points = zoo_report.plot_points(zoo_report.load_zoo(tmp_path), {}, {"two-stage": seeds}, {},
                                    budget_curve_links=[zoo.PLOTTED_BUDGET_LINK])
    family = f"two-stage, under a byte budget, context-coded in bundles of <= {zoo.BUNDLE_BYTES} B"
    curve = [p for p in points if p.get("family") == family]
    assert [p["bytes_per_agent_frame"] for p in curve] == [9254.0, 4090.0]  # the fixed-rate budgets are off it
    assert curve[1]["ap50"] == pytest.approx((38 + 37 + 36) / 3 / frames)
    assert not [p for p in points if "stage prefixes" in p["family"]]  # none asked for
    for seed, name in enumerate(seeds[:2]):  # context-coded whole maps, every stage and stage 0, on two seeds
        for evaluation, hits, sent in ((zoo.CONTEXT, 36, 4719.0), (zoo.CONTEXT_PREFIXES[0], 35, 1178.0)):
            _fake_evaluation(tmp_path / name, [i < hits - seed for i in range(frames)], codec="revqom",
                             tag=evaluation.tag, n_q=3, K=64, bytes_per_agent_frame=sent,
                             link=evaluation.link().to_dict())
    found = zoo_report.load_zoo(tmp_path)
    points = zoo_report.plot_points(found, {}, {"two-stage": seeds}, {}, budget_curve_links=[zoo.PLOTTED_BUDGET_LINK],
                                    prefix_curve_coding="context")
    prefixes = [p for p in points if p.get("family") == "two-stage, context-coded stage prefixes"]
    assert [p["bytes_per_agent_frame"] for p in prefixes] == [4719.0, 1178.0]
    assert prefixes[1]["ap50"] == pytest.approx((35 + 34) / 2 / frames)  # over the seeds that have the curve
    assert prefixes[1]["method"] == "two-stage, context-coded stage prefixes, mean of 2 seeds +- 1 std"
    assert len([p for p in points if p.get("family") == family]) == 2  # the budget curve is still drawn
    assert zoo_report.is_coded_whole_map({"link": zoo.CONTEXT.link().to_dict()}, "context")
    assert not zoo_report.is_coded_whole_map({"link": bundled.link().to_dict()}, "context")
    learned = zoo.MAP_FILL_NETWORK[0]  # the learned coding's whole-map prefixes under a budget, every seed
    for seed, name in enumerate(seeds):
        _fake_evaluation(tmp_path / name, [i < 37 - seed for i in range(frames)], codec="revqom", tag=learned.tag,
                         n_q=3, K=64, bytes_per_agent_frame=2870.0, link=learned.link().to_dict())
    points = zoo_report.plot_points(zoo_report.load_zoo(tmp_path), {}, {"two-stage": seeds}, {},
                                    budget_curve_links=zoo.PLOTTED_BUDGET_LINKS)
    network = [p for p in points if p.get("family") == "two-stage, under a byte budget, the largest whole-map "
               f"prefix first, network-coded in bundles of <= {zoo.BUNDLE_BYTES} B"]
    assert [p["bytes_per_agent_frame"] for p in network] == [9254.0, 2870.0]
    assert network[1]["ap50"] == pytest.approx((37 + 36 + 35) / 3 / frames)
    assert len([p for p in points if p.get("family") == family]) == 2  # the context-coded curve stays


def test_learned_coding_models_and_their_table(tmp_path: Path) -> None:
    from revqom_plugin.experiments.zoo_report import learned_coding_table

    known = zoo.zoo_by_name()
    assert set(zoo.LEARNED_CODING_MODELS) <= set(known) and len(set(zoo.LEARNED_CODING_MODELS)) == len(zoo.SEEDS)
    assert all("revqom" in name for name in zoo.LEARNED_CODING_MODELS)
    assert learned_coding_table(tmp_path) == "No learned-coding measurement in the zoo.\n"
    entries = zoo.learned_coding_entries(list(known.values()))
    assert [e.name for e in entries] == list(zoo.LEARNED_CODING_MODELS)
    assert all(e.evaluations == zoo.MAP_FILL_NETWORK for e in entries)
    learned = zoo.MAP_FILL_NETWORK[2]
    assert learned.tag == "budget1024_map_network_bundle1400" and learned.table_frames == 0  # no tables needed
    assert learned.link() == Link(coding="network", max_bytes=1024, fill="map", tile_size=8, priority="features",
                                  bundle_bytes=zoo.BUNDLE_BYTES)
    assert zoo_report.what_is_sent({"link": learned.link().to_dict()}) == (
        "1024 B budget, network-coded: the largest whole-map stage prefix in one message, else 8x8 tiles in "
        "bundles of <= 1400 B, stage 0 of every tile first")

    def rate(bytes_per_map: float) -> dict:
        bpp = bytes_per_map * 8 / 4096
        return {"bytes_per_map": bytes_per_map, "bits_per_pixel": bpp, "bits_per_pixel_interval": [bpp - 0.1, bpp + 0.1]}

    (tmp_path / "model_a").mkdir()
    (tmp_path / "model_a" / "learned_coding.json").write_text(json.dumps({
        "rates": {"fixed": rate(9270), "order0": rate(6700), "context": rate(4700), "context_matched": rate(4600),
                  "network": rate(3100),
                  "network_stages1": rate(900), "network_stages2": rate(2000)},
        "network": {"ideal_bits_per_pixel_per_stage": [1.7, 2.0, 2.2], "train_maps": 600, "steps_per_stage": 600,
                    "train_seconds": 690.0},
        "encode_ms_per_map": 80.0, "decode_ms_per_map": 120.0}))
    table = learned_coding_table(tmp_path)
    row = next(line for line in table.splitlines() if line.startswith("| model_a"))
    assert "3100 B, 6.05 [5.95, 6.15]" in row and "4600 B, 8.98" in row and "900 B, 1.76" in row and "1.70, 2.00, 2.20" in row
    assert "600, 600, 2x5, 12" in row and "80 / 120" in row  # no window recorded: release 22-23's 2 x 5
