"""The one error type a user is meant to see.

`UserError` carries a one-line message that says what is wrong and how to fix it. The command line
prints it without a traceback (unless `--debug`) and exits with code 1. Stages raise it for input
they cannot use (no surviving feature, an empty demonstration set); `schemas` raises its subclass
`ArtifactError` for files it cannot accept. Anything else is a bug and keeps its traceback.
"""

from __future__ import annotations


class UserError(ValueError):
    """A problem with the user's input, explained in one line."""
