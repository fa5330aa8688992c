"""The one error type every noe layer raises for bad input, and the refusal it is made from.

``noe`` catches :class:`NoeError` (and ``OSError``) and prints its message as a single line on
stderr with exit code 2; servers turn it into an error reply. Anything else escaping is a bug and
keeps its traceback.

A :class:`Refusal` is the same message as a value: where not answering is one of the answers (a
goal under the terrain, a plan that does not move the vehicle), a routine returns it and its
caller chooses whether to raise it, report it, or try another way.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass


class NoeError(ValueError):
    """Bad input: the message is one line that says what is wrong and what to do."""


@dataclass(frozen=True)
class Refusal:
    """Why a request cannot be answered, as a value rather than an exception."""

    reason: str
    """One line in plain words, as a :class:`NoeError` would say it."""

    def __post_init__(self) -> None:
        if not self.reason:
            raise NoeError("Refusal.reason must say why")

    def error(self) -> NoeError:
        """The refusal as the error to raise."""
        return NoeError(self.reason)


def alternatives(options: Sequence[str]) -> str:
    """``"a, b or c"``: the options of a choice, for an error that names them."""
    return options[0] if len(options) == 1 else f"{', '.join(options[:-1])} or {options[-1]}"
