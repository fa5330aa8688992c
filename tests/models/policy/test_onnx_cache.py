"""The ONNX export a checkpoint is served from: beside it, in the user cache, stale ones replaced."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

from models.policy.inference import PolicyPlanner
from models.policy.onnx_cache import onnx_for_checkpoint
from models.policy.onnx_runtime import OnnxPolicy, checkpoint_sha256
from terrains.errors import NoeError

INPUTS = [np.random.default_rng(3).random(s, dtype=np.float32) for s in ((1, 3, 32, 32), (1, 3, 32, 32), (1, 2), (1, 3))]


@pytest.fixture
def cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv("NOE_CACHE_DIR", str(tmp_path / "cache"))
    return tmp_path / "cache" / "onnx"


@contextmanager
def in_an_unwritable_folder(checkpoint: Path) -> Iterator[Path]:
    """The checkpoint as ``/proc/self/fd/N`` (N an open descriptor of it): a folder that refuses new
    files to every user, root included (permission bits do not stop root; procfs makes no files),
    so the read-only install is the same on every Linux machine."""
    fd = os.open(checkpoint, os.O_RDONLY)
    try:
        yield Path(f"/proc/self/fd/{fd}")
    finally:
        os.close(fd)


def test_a_checkpoint_is_exported_beside_itself_once_and_again_when_it_changes(tmp_path, cache, write_tiny_checkpoint):
    ckpt = write_tiny_checkpoint(tmp_path / "ours.pt")
    beside = tmp_path / "ours.onnx"
    planner = PolicyPlanner.load(ckpt)
    assert (planner.backend, planner.source) == ("onnx", str(beside))
    assert OnnxPolicy(beside).checkpoint_sha256 == checkpoint_sha256(ckpt)
    first = planner.network(*INPUTS)
    stamp = beside.stat().st_mtime_ns
    assert PolicyPlanner.load(ckpt).source == str(beside) and beside.stat().st_mtime_ns == stamp  # reused

    write_tiny_checkpoint(ckpt, seed=1)  # retrained under the same name: the export beside it is stale
    retrained = PolicyPlanner.load(ckpt)
    assert OnnxPolicy(beside).checkpoint_sha256 == checkpoint_sha256(ckpt) and beside.stat().st_mtime_ns != stamp
    torch_out = PolicyPlanner.load(ckpt, backend="torch").network(*INPUTS)
    for got, want, old in zip(retrained.network(*INPUTS), torch_out, first, strict=True):
        assert np.allclose(got, want, atol=1e-4) and not np.allclose(got, old, atol=1e-4)
    assert not list(tmp_path.glob("*.tmp")) and not cache.exists()


def test_an_unwritable_folder_sends_the_export_to_the_user_cache(tmp_path, cache, write_tiny_checkpoint):
    folder = tmp_path / "shipped"
    with in_an_unwritable_folder(write_tiny_checkpoint(folder / "bc.pt", method="bc")) as ckpt:
        cached = cache / f"{ckpt.stem}-{checkpoint_sha256(ckpt)[:16]}.onnx"
        planner = PolicyPlanner.load(ckpt)
        assert planner.source == str(cached) and planner.method == "bc"
        assert [p.name for p in folder.iterdir()] == ["bc.pt"]  # nothing beside the file itself either
        stamp = cached.stat().st_mtime_ns
        assert PolicyPlanner.load(ckpt).source == str(cached) and cached.stat().st_mtime_ns == stamp


def test_a_file_beside_the_checkpoint_that_noe_did_not_export_is_left_alone(tmp_path, cache, write_tiny_checkpoint):
    ckpt = write_tiny_checkpoint(tmp_path / "ours.pt")
    foreign = tmp_path / "ours.onnx"
    foreign.write_bytes(b"someone else's model")
    planner = PolicyPlanner.load(ckpt)
    assert Path(planner.source).parent == cache and foreign.read_bytes() == b"someone else's model"


def test_without_torch_a_checkpoint_needs_its_export(tmp_path, write_tiny_checkpoint, torchless_env):
    """Without torch no export can be made: one line saying what to run; with the export, it plans."""
    ckpt = write_tiny_checkpoint(tmp_path / "ours.pt")
    script = ("import sys\nfrom models.policy.inference import PolicyPlanner\nfrom terrains.errors import NoeError\n"
              "try:\n    p = PolicyPlanner.load(sys.argv[1], backend=sys.argv[2])\n    print('loaded', p.backend, p.source)\n"
              "except NoeError as exc:\n    print(exc)\n")
    env = {**torchless_env, "NOE_CACHE_DIR": str(tmp_path / "cache")}

    def load(backend: str = "onnx") -> str:
        result = subprocess.run([sys.executable, "-c", script, str(ckpt), backend], capture_output=True, text=True,
                                env=env, timeout=120)
        assert result.returncode == 0, result.stderr[-2000:]
        return result.stdout.strip()

    refused = load()
    assert "no ONNX export of its own" in refused and f"noe export-onnx --checkpoint {ckpt}" in refused
    assert len(refused.splitlines()) == 1
    onnx_for_checkpoint(ckpt)  # here, with torch
    assert load() == f"loaded onnx {tmp_path / 'ours.onnx'}"
    assert load("torch") == "the torch backend needs torch: pip install 'noe[train]', or use the onnx backend"


def test_bad_backends_and_missing_checkpoints_are_refused(tmp_path):
    with pytest.raises(NoeError, match="onnx or torch"):
        PolicyPlanner.load(tmp_path / "ours.pt", backend="tensorrt")  # type: ignore[arg-type]
    with pytest.raises(NoeError, match="does not exist"):
        PolicyPlanner.load(tmp_path / "ours.pt")


def test_noe_export_onnx_writes_beside_the_checkpoint_by_default(tmp_path, write_tiny_checkpoint, capsys):
    import noe

    one, two = write_tiny_checkpoint(tmp_path / "a.pt"), write_tiny_checkpoint(tmp_path / "b.pt", seed=2)
    assert noe.main(["export-onnx", "--checkpoint", str(one), "--checkpoint", str(two)]) == 0
    for ckpt in (one, two):
        assert OnnxPolicy(ckpt.with_suffix(".onnx")).checkpoint_sha256 == checkpoint_sha256(ckpt)
    assert noe.main(["export-onnx", "--checkpoint", str(one), "--checkpoint", str(two), "--out", "x.onnx"]) == 2
    assert "one --checkpoint" in capsys.readouterr().err
