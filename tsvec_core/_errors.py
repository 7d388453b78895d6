"""Errors raised on bad input.

Every error that a user can cause (a bad file, a bad parameter) is a :class:`TsvecInputError`
whose message names the offending file or parameter and says what is wrong, so that the CLI and
the app can show it as one line instead of a traceback.
"""

from __future__ import annotations


class TsvecInputError(ValueError):
    """Bad input: a file that cannot be read or a parameter out of range."""
