"""A refusal is a NoeError's message as a value: it must say why, and raises as that error."""

from __future__ import annotations

import pytest

from terrains import NoeError, Refusal


def test_a_refusal_says_why_and_raises_as_a_noe_error() -> None:
    refusal = Refusal("the goal is under the terrain")
    with pytest.raises(NoeError, match="^the goal is under the terrain$"):
        raise refusal.error()
    with pytest.raises(NoeError, match="Refusal.reason must say why"):
        Refusal("")
