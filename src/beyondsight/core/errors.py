"""The error type of bad user input: the CLI prints its one-line message and exits with code 2."""

from __future__ import annotations


class BeyondSightError(ValueError):
    """Bad input or arguments; the message is one line naming the file, record and field."""
