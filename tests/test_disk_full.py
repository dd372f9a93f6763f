"""A full disk while a run writes its checkpoint or summary: one line saying so and how to finish the run,
no temporary file left, and ``robonet resume`` finishes it once the space is back.

The disk is not really filled: ``torch.save`` (the checkpoint's writer) and ``Path.write_text``
(the summary's) are made to fail the way a full disk makes them fail, after writing part of the file.
"""

import errno
import json
from pathlib import Path

import pytest
import torch

from robonet import cli
from robonet.core.diskwrite import RecordWriteError, is_disk_full, write_text_atomic

ROOT = Path(__file__).resolve().parents[1]
TOY = str(ROOT / "recipes" / "toy.yaml")
TINY_TOY = ["--set", "generator.iterations=3", "--set", "generator.batch_size=4", "--set", "generator.progress=false",
            "--set", "generator.checkpoint_every=1"]


def _full_disk_save(fail_on_call: int, error: BaseException):
    """``torch.save`` that writes a few bytes and then fails like a full disk on its ``fail_on_call``-th call."""
    real, calls = torch.save, {"n": 0}

    def save(obj, f, *args, **kwargs):
        calls["n"] += 1
        if calls["n"] < fail_on_call:
            return real(obj, f, *args, **kwargs)
        Path(f).write_bytes(b"PK\x03\x04 half a zip")
        raise error

    return save


@pytest.mark.parametrize("error, fail_on_call", [
    (OSError(errno.ENOSPC, "No space left on device"), 1),            # the first checkpoint: none exists yet
    (RuntimeError("[enforce fail at inline_container.cc:603] . unexpected pos 4160 vs 4054"), 2),  # torch's words
])
def test_a_full_disk_is_one_line_and_resume_finishes_the_run(tmp_path, capsys, monkeypatch, error, fail_on_call):
    run = tmp_path / "run"
    monkeypatch.setattr(torch, "save", _full_disk_save(fail_on_call, error))
    assert cli.main(["run", TOY, *TINY_TOY, "--out", str(run)]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert "the disk is full" in err and f"robonet resume {run}" in err and "nothing evaluated is lost" in err
    assert not list(run.glob("*.tmp")), "a temporary checkpoint was left behind"
    assert (run / "checkpoint.pt").is_file() == (fail_on_call > 1)   # the previous checkpoint stays whole
    assert not (run / "summary.json").exists()

    monkeypatch.undo()   # space freed
    assert cli.main(["resume", str(run)]) == 0
    assert json.loads((run / "summary.json").read_text())["iterations"] == 3


def test_a_full_disk_while_writing_the_summary_leaves_no_partial_file(tmp_path):
    target = tmp_path / "summary.json"
    target.write_text("{}")

    def write_part(self, text, *args, **kwargs):
        Path.write_bytes(self, text[:5].encode())
        raise OSError(errno.ENOSPC, "No space left on device")

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(Path, "write_text", write_part)
        with pytest.raises(RecordWriteError) as caught:
            write_text_atomic(target, json.dumps({"iterations": 3}))
    assert caught.value.disk_full and is_disk_full(caught.value) and caught.value.path == target
    assert target.read_text() == "{}" and [p.name for p in tmp_path.iterdir()] == ["summary.json"]


def test_other_write_failures_are_not_called_a_full_disk():
    assert not is_disk_full(OSError(errno.EACCES, "Permission denied"))
    assert not is_disk_full(RuntimeError("shape mismatch"))
    assert is_disk_full(OSError(errno.ENOSPC, "No space left on device"))
