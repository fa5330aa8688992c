"""A refusal is a NoeError's message as a value; an error naming choices lists them as a sentence."""

from __future__ import annotations

import pytest

from terrains import NoeError, Refusal
from terrains.errors import alternatives


def test_a_refusal_says_why_and_raises_as_a_noe_error() -> None:
    refusal = Refusal("the goal is under the terrain")
    with pytest.raises(NoeError, match="^the goal is under the terrain$"):
        raise refusal.error()
    with pytest.raises(NoeError, match="Refusal.reason must say why"):
        Refusal("")


def test_alternatives_reads_as_a_sentence() -> None:
    assert alternatives(["onnx"]) == "onnx"
    assert alternatives(["onnx", "torch"]) == "onnx or torch"
    assert alternatives(("subpixel", "training", "full")) == "subpixel, training or full"
