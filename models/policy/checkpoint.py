"""Policy checkpoints: one ``torch.save`` file that rebuilds the model from itself alone.

A checkpoint is a dict of plain types and tensors (loaded with ``weights_only=True``, so a
file cannot run code):

- ``format``: :data:`FORMAT`; ``config``: the full ``NoeConfig.to_dict()``; ``method``:
  ``"ours"`` or ``"bc"``; ``terrain_id`` and ``dataset_id``: what it was trained on;
- ``model``: the policy's state dict; ``optimizer`` and ``scheduler``: their state dicts, for
  ``--resume``; ``epoch``: epochs completed; ``history``: one dict of losses per epoch.

A *shipped* checkpoint (:func:`ship_checkpoint`, ``noe ship-checkpoint``) leaves the optimizer
and scheduler out: Adam's two moments are twice the model's size, and only ``--resume`` needs
them; it plans, evaluates and exports like any other, and a resume from it is refused.

Writes are atomic (a temporary file renamed over the target), so an interrupted run never
leaves a half-written checkpoint behind. Anything else — a truncated or foreign file, missing
keys, another preset or method than the caller expects — is refused with a one-line NoeError.
"""

from __future__ import annotations

import pickle
import zipfile
from pathlib import Path
from typing import Any

import torch

from terrains.atomic import atomic_path
from terrains.errors import NoeError

from ..config import NoeConfig

FORMAT = "noe-policy-1"
"""Version tag of the checkpoint layout."""

REQUIRED = ("format", "config", "method", "terrain_id", "dataset_id", "model", "epoch", "history")
"""Keys every checkpoint has."""
TRAINING_STATE = ("optimizer", "scheduler")
"""Keys a training run writes for ``--resume`` and a shipped checkpoint leaves out."""


def save_checkpoint(path: str | Path, checkpoint: dict[str, Any], *, training_state: bool = True) -> Path:
    """Write ``checkpoint`` (the dict above; ``config`` a NoeConfig) atomically; returns the path.

    ``training_state=False`` writes it without the optimizer and scheduler (a shipped checkpoint).
    """
    wanted = REQUIRED + TRAINING_STATE if training_state else REQUIRED
    missing = [k for k in wanted if k != "format" and k not in checkpoint]
    if missing:
        raise NoeError(f"checkpoint for {path} lacks {', '.join(missing)}")
    path = Path(path)
    config = checkpoint["config"]
    raw = config.to_dict() if isinstance(config, NoeConfig) else config
    kept = {k: v for k, v in checkpoint.items() if training_state or k not in TRAINING_STATE}
    with atomic_path(path) as tmp:
        torch.save({"format": FORMAT, **kept, "config": raw}, tmp)
    return path


def save_untrained_checkpoint(path: str | Path, config: NoeConfig, method: str, terrain_id: str,
                              dataset_id: str = "untrained") -> Path:
    """A freshly initialised policy saved the way training saves it: a real, servable checkpoint for
    tests and benchmarks that need one without training it."""
    from .network import build_policy

    return save_checkpoint(path, {
        "config": config, "method": method, "terrain_id": terrain_id, "dataset_id": dataset_id,
        "model": build_policy(config).state_dict(), "optimizer": {}, "scheduler": {}, "epoch": 0,
        "history": [],
    })
def ship_checkpoint(source: str | Path, out: str | Path) -> Path:
    """Copy a checkpoint without its optimizer and scheduler state (about a third of the size)."""
    return save_checkpoint(out, load_checkpoint(source), training_state=False)


def load_checkpoint(path: str | Path, *, preset: str | None = None, method: str | None = None,
                    map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read and check a checkpoint; ``preset``/``method``, when given, must match the file's."""
    path = Path(path)
    if not path.is_file():
        raise NoeError(f"checkpoint {path} does not exist")
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except (RuntimeError, EOFError, OSError, pickle.UnpicklingError, zipfile.BadZipFile, ValueError) as exc:
        raise NoeError(f"{path} is not a noe checkpoint: {_unreadable_why(path, exc)}") from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise NoeError(f"checkpoint {path} is not a noe policy checkpoint (format {FORMAT!r} expected)")
    missing = [k for k in REQUIRED if k not in ckpt]
    if missing:
        raise NoeError(f"checkpoint {path} is incomplete: missing {', '.join(missing)}")
    config = NoeConfig.from_dict(ckpt["config"])
    if preset is not None and config.preset != preset:
        raise NoeError(f"checkpoint {path} is from preset {config.preset!r}, not {preset!r}")
    if method is not None and ckpt["method"] != method:
        raise NoeError(f"checkpoint {path} was trained with method {ckpt['method']!r}, not {method!r}")
    ckpt["config"] = config
    return ckpt


def _unreadable_why(path: Path, exc: BaseException) -> str:
    """Why ``torch.load`` refused the file, in our words: torch's own message advises loading it
    with ``weights_only=False``, which would run whatever code the file holds."""
    if not zipfile.is_zipfile(path):
        return "it is not a torch archive (truncated, or another kind of file)"
    if isinstance(exc, pickle.UnpicklingError):
        return "it holds Python objects besides tensors and plain values, which a noe checkpoint never does"
    return "its archive is damaged (truncated or modified after it was written)"

