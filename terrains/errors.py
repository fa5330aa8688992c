"""The one error type every noe layer raises for bad input.

``noe`` catches it (and ``OSError``) and prints its message as a single line on stderr with exit
code 2; servers turn it into an error reply. Anything else escaping is a bug and keeps its
traceback.
"""


class NoeError(ValueError):
    """Bad input: the message is one line that says what is wrong and what to do."""
