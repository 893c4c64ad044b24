"""Nothing lost, nothing mixed: run folders, atomic checkpoints, strict resume, one-line errors."""

from __future__ import annotations

import copy
import json
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch

pytest.importorskip("opencood")

from revqom_plugin.cli import run_tool  # noqa: E402
from revqom_plugin.errors import UserError  # noqa: E402
from revqom_plugin.opencood import inference, train  # noqa: E402
from revqom_plugin.opencood.checkpoint import CheckpointError, latest_checkpoint, read_train_state  # noqa: E402
from revqom_plugin.opencood.datasets import DatasetError, build_dataset  # noqa: E402
from revqom_plugin.opencood.hypes import save_hypes  # noqa: E402
from revqom_plugin.opencood.run_dir import RunDirectory, RunDirectoryError, atomic_write  # noqa: E402

from support.opv2v import tiny_hypes  # noqa: E402

FAST = ["--max_batches", "1", "--num_workers", "0", "--device", "cpu", "--no_validation"]


@pytest.fixture(scope="module")
def hypes_file(opv2v_root: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    hypes = copy.deepcopy(tiny_hypes("point_pillar_fcooper", opv2v_root))
    hypes["train_params"]["batch_size"] = 1
    hypes["model"]["args"]["compression"] = "revqom"
    hypes["model"]["args"]["revqom"] = {"codebook_size": 16, "num_stages": 2}
    path = tmp_path_factory.mktemp("hypes") / "revqom.yaml"
    save_hypes(hypes, path)
    return path


@pytest.fixture(scope="module")
def one_epoch(hypes_file: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A run folder after one saved epoch."""
    out = tmp_path_factory.mktemp("runs") / "one_epoch"
    assert train.main(["--hypes_yaml", str(hypes_file), "--out", str(out), "--epochs", "1", *FAST]) == 0
    return out


def test_a_used_folder_is_refused_unless_resumed_or_overwritten(hypes_file: Path, one_epoch: Path,
                                                                 tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    run = tmp_path / "run"
    shutil.copytree(one_epoch, run)
    (run / "net_epoch2.pth").write_bytes((run / "net_epoch1.pth").read_bytes())  # a stale later checkpoint
    capsys.readouterr()
    assert train.main(["--hypes_yaml", str(hypes_file), "--out", str(run), "--epochs", "1", *FAST]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "already holds a run" in err and "--overwrite" in err
    assert (run / "net_epoch2.pth").is_file()  # nothing was touched
    assert train.main(["--hypes_yaml", str(hypes_file), "--out", str(run), "--epochs", "1", "--overwrite",
                       *FAST]) == 0
    assert latest_checkpoint(str(run))[1] == 1 and not (run / "net_epoch2.pth").exists()  # the stale one is gone


def test_two_runs_cannot_write_into_one_folder(hypes_file: Path, tmp_path: Path,
                                               capsys: pytest.CaptureFixture) -> None:
    run = tmp_path / "run"
    with RunDirectory(run):
        with pytest.raises(RunDirectoryError, match="in use by another run"):
            RunDirectory(run).__enter__()
        assert train.main(["--hypes_yaml", str(hypes_file), "--out", str(run), "--epochs", "1", *FAST]) == 2
        assert "in use by another run" in capsys.readouterr().err
    with RunDirectory(run):  # the lock went with the first run
        pass


def test_atomic_write_leaves_the_old_file_when_writing_fails(tmp_path: Path) -> None:
    path = tmp_path / "state.pth"
    path.write_bytes(b"old")

    def fail(temporary: Path) -> None:
        temporary.write_bytes(b"half")
        raise OSError("disk full")

    with pytest.raises(OSError):
        atomic_write(path, fail)
    assert path.read_bytes() == b"old" and [p.name for p in tmp_path.iterdir()] == ["state.pth"]


class Killed(BaseException):
    """Stands for kill -9 in the middle of a save (nothing after it runs)."""


#: file operations of one checkpoint save: 2 x torch.save, 4 x os.fsync, 2 x os.replace
SAVE_OPERATIONS = 8


def save_killed_at(monkeypatch: pytest.MonkeyPatch, folder: Path, crash_at: int) -> None:
    """Save epochs 1 and 2 of a small model into ``folder``; the epoch-2 save dies at its
    ``crash_at``-th file operation (counted from 1; > SAVE_OPERATIONS: it completes)."""
    from revqom_plugin.opencood import checkpoint, run_dir

    model = torch.nn.Linear(4, 2)
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    scheduler = torch.optim.lr_scheduler.StepLR(optimizer, step_size=1)
    for epoch in (1, 2):
        model(torch.randn(3, 4)).sum().backward()
        optimizer.step()
        scheduler.step()
        if epoch == 2:
            count = [0]

            def counted(function):
                def wrapper(*args, **kwargs):
                    count[0] += 1
                    if count[0] == crash_at:
                        raise Killed
                    return function(*args, **kwargs)
                return wrapper

            monkeypatch.setattr(checkpoint.torch, "save", counted(torch.save))
            monkeypatch.setattr(run_dir.os, "fsync", counted(run_dir.os.fsync))
            monkeypatch.setattr(run_dir.os, "replace", counted(run_dir.os.replace))
        try:
            checkpoint.save_checkpoint(model, optimizer, scheduler, folder, epoch)
        except Killed:
            return
        finally:
            monkeypatch.undo()


@pytest.mark.parametrize("crash_at", range(1, SAVE_OPERATIONS + 2))
def test_a_kill_at_any_point_of_saving_loses_no_epoch(monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
                                                      crash_at: int) -> None:
    save_killed_at(monkeypatch, tmp_path, crash_at)
    epoch = latest_checkpoint(str(tmp_path))[1]
    # the model file is renamed into place last (operation 7; 8 syncs the folder)
    assert epoch == (2 if crash_at >= SAVE_OPERATIONS else 1)
    state = read_train_state(tmp_path, epoch)  # never a missing or truncated state: no silent reset
    assert state["epoch"] == epoch and state["optimizer"]["state"]
    torch.load(tmp_path / f"net_epoch{epoch}.pth", weights_only=True)


def test_a_killed_training_process_resumes_from_its_last_whole_epoch(one_epoch: Path, tmp_path: Path) -> None:
    """A real process, killed (os._exit(137), as kill -9) between the two files of its epoch-2 save."""
    run = tmp_path / "run"
    shutil.copytree(one_epoch, run)
    script = tmp_path / "killed_run.py"
    script.write_text(textwrap.dedent("""
        import os, sys
        from revqom_plugin.opencood import checkpoint, train
        write = checkpoint.atomic_write
        def write_then_die(path, function):
            written = write(path, function)
            if "train_state_epoch2" in str(path):
                os._exit(137)
            return written
        checkpoint.atomic_write = write_then_die
        sys.exit(train.main(sys.argv[1:]))
    """))
    result = subprocess.run([sys.executable, str(script), "--model_dir", str(run), "--epochs", "2", *FAST],
                            capture_output=True, text=True, timeout=600)
    assert result.returncode == 137, result.stderr[-2000:]
    assert latest_checkpoint(str(run))[1] == 1 and (run / "train_state_epoch2.pth").is_file()
    assert train.main(["--model_dir", str(run), "--epochs", "2", *FAST]) == 0
    assert latest_checkpoint(str(run))[1] == 2 and read_train_state(run, 2)["epoch"] == 2


def test_resume_without_or_with_a_broken_train_state_is_an_error(one_epoch: Path, tmp_path: Path,
                                                                capsys: pytest.CaptureFixture) -> None:
    run = tmp_path / "run"
    shutil.copytree(one_epoch, run)
    state_file = run / "train_state_epoch1.pth"
    state_file.write_bytes(b"")  # what a kill between the two files used to leave
    with pytest.raises(CheckpointError, match="reset_optimizer"):
        read_train_state(run, 1)
    capsys.readouterr()
    assert train.main(["--model_dir", str(run), "--epochs", "2", *FAST]) == 2
    assert "train_state_epoch1.pth" in capsys.readouterr().err
    state_file.unlink()
    assert train.main(["--model_dir", str(run), "--epochs", "2", *FAST]) == 2
    assert "missing" in capsys.readouterr().err
    assert train.main(["--model_dir", str(run), "--epochs", "2", "--reset_optimizer", *FAST]) == 0


def test_missing_or_empty_data_folders_name_what_was_expected(opv2v_root: Path, tmp_path: Path) -> None:
    hypes = copy.deepcopy(tiny_hypes("point_pillar_fcooper", opv2v_root))
    hypes["root_dir"] = str(tmp_path / "nowhere")
    with pytest.raises(DatasetError, match=r"root_dir: .*nowhere does not exist.*<scenario>/<agent id>"):
        build_dataset(hypes, train=True)
    (tmp_path / "empty").mkdir()
    hypes["root_dir"] = str(tmp_path / "empty")
    with pytest.raises(DatasetError, match="holds no scenario folder"):
        build_dataset(hypes, train=True)
    (tmp_path / "empty" / "scenario" / "1000").mkdir(parents=True)
    with pytest.raises(DatasetError, match=r"\.yaml frame"):
        build_dataset(hypes, train=True)


def test_user_errors_are_one_line_and_exit_2_debug_shows_the_traceback(one_epoch: Path, tmp_path: Path,
                                                                      capsys: pytest.CaptureFixture) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("model: {core_method: point_pillar_fcooper, args: {compression: revqom, revqom: {codebook_size: 3}}}\n")
    assert train.main(["--hypes_yaml", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("revqom-train: error:") and err.count("\n") == 1 and "codebook_size" in err
    assert train.main(["--hypes_yaml", str(tmp_path / "missing.yaml")]) == 2
    assert "missing.yaml" in capsys.readouterr().err
    assert inference.main(["--model_dir", str(one_epoch), "--max_frames", "0"]) == 2  # argparse: usage + error
    assert "--max_frames must be >= 1" in capsys.readouterr().err
    with pytest.raises(UserError):
        train.main(["--hypes_yaml", str(bad), "--debug"])


def test_ctrl_c_stops_cleanly() -> None:
    def interrupted(argv: list[str]) -> int:
        raise KeyboardInterrupt

    assert run_tool("revqom-test", interrupted, []) == 130
    with pytest.raises(KeyboardInterrupt):
        run_tool("revqom-test", interrupted, ["--debug"])


def test_summaries_are_strict_json(one_epoch: Path) -> None:
    summary = inference.evaluate(str(one_epoch), max_frames=1, num_workers=0, device_name="cpu", tag="strict")
    text = (one_epoch / "eval_summary_strict.json").read_text()
    assert "NaN" not in text and json.loads(text)["num_frames"] == summary["num_frames"] == 1
    assert torch.isfinite(torch.tensor(summary["bytes_per_agent_frame"]))
