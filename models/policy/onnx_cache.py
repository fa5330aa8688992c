"""Which ONNX file runs a checkpoint: the export beside it, a cached one, or a fresh export.

Serving runs the policies on onnxruntime, which needs no torch. For a checkpoint ``X.pt``,
:func:`onnx_for_checkpoint` returns the ONNX export of exactly that file (its SHA-256 is recorded
in the export's metadata), found or made in this order:

1. ``X.onnx`` beside the checkpoint, if it records the checkpoint's hash: how the shipped
   policies (``models/checkpoints/{bc,ours}.onnx``, written by ``noe export-onnx``) serve
   without torch;
2. ``<user cache>/onnx/X-<hash[:16]>.onnx``, where an earlier export had to go;
3. a fresh export (this needs torch): to ``X.onnx`` beside the checkpoint, or, where that folder
   is not writable or ``X.onnx`` is a file noe did not export, to the user cache.

An ``X.onnx`` exported from an earlier checkpoint of the same name is never run: its hash differs,
so it is exported again (or, without torch, refused with a line that says what to run). The user
cache is ``$NOE_CACHE_DIR``, else ``$XDG_CACHE_HOME/noe``, else ``~/.cache/noe``.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from terrains.errors import NoeError

from .onnx_runtime import OnnxPolicy, checkpoint_sha256

SHIPPED_CHECKPOINTS = Path(__file__).resolve().parent.parent / "checkpoints"
"""Where the shipped ``bc.pt`` / ``ours.pt`` and their ``.onnx`` exports live."""
CACHE_ENV = "NOE_CACHE_DIR"
"""Environment variable that overrides the user cache folder."""


def user_cache_dir() -> Path:
    """The folder for exports that cannot go beside their checkpoint."""
    if os.environ.get(CACHE_ENV):
        return Path(os.environ[CACHE_ENV]) / "onnx"
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "noe" / "onnx"


def onnx_for_checkpoint(checkpoint: str | Path, *, threads: int | None = 1) -> OnnxPolicy:
    """The checkpoint's policy on onnxruntime, from the export beside it, the cache, or a new export."""
    checkpoint = Path(checkpoint)
    if not checkpoint.is_file():
        raise NoeError(f"checkpoint {checkpoint} does not exist")
    digest = checkpoint_sha256(checkpoint)
    beside = checkpoint.with_suffix(".onnx")
    cached = user_cache_dir() / f"{checkpoint.stem}-{digest[:16]}.onnx"
    beside_policy = _noe_export(beside, threads)
    if beside_policy is not None and beside_policy.checkpoint_sha256 == digest:
        return beside_policy
    cached_policy = _noe_export(cached, threads)
    if cached_policy is not None and cached_policy.checkpoint_sha256 == digest:
        return cached_policy
    may_replace = not beside.exists() or beside_policy is not None  # absent, or a stale export of ours
    target = beside if may_replace and _writable(beside.parent) else cached
    _export(checkpoint, target, (beside, cached))
    return OnnxPolicy(target, threads=threads)


def _noe_export(path: Path, threads: int | None) -> OnnxPolicy | None:
    """The ONNX policy at ``path`` if it is a loadable noe export, else None."""
    if not path.is_file():
        return None
    try:
        return OnnxPolicy(path, threads=threads)
    except NoeError:
        return None


def _writable(folder: Path) -> bool:
    try:
        with tempfile.TemporaryFile(dir=folder):
            return True
    except OSError:
        return False


def _export(checkpoint: Path, target: Path, looked_at: tuple[Path, Path]) -> None:
    try:
        import onnx  # noqa: F401  (both only to export)
        import torch  # noqa: F401
    except ImportError as exc:
        raise NoeError(f"checkpoint {checkpoint} has no ONNX export of its own (looked for {looked_at[0]} and "
                       f"{looked_at[1]}) and {exc.name or 'torch'} is not installed to make one: run "
                       f"`noe export-onnx --checkpoint {checkpoint}` where it is (pip install 'noe[train]'), "
                       "or pass the .onnx file") from None
    from .onnx_export import export_onnx

    try:
        export_onnx(checkpoint, target)
    except OSError as exc:
        raise NoeError(f"cannot write the ONNX export of {checkpoint} to {target}: {exc}") from None
