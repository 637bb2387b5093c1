"""Errors that mean "the user asked for something wrong", as opposed to bugs.

The CLI prints a `UserError` as one line on stderr and exits non-zero, without a traceback.
This module is a leaf: it imports nothing of ours, so every layer may raise these.
"""


class UserError(ValueError):
    """Bad input: the message says what is wrong and how to fix it."""
