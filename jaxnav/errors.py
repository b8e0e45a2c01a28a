"""jaxnav's own exception types: every user-caused problem is raised as one of these.

Messages name the file, the field (row/column) and the fix.  The CLI turns any
:class:`JaxnavError` into one line on stderr and exit status 2.
"""

from __future__ import annotations

import os


class JaxnavError(Exception):
    """Base class of every error a user can cause (bad files, bad options)."""


class InputError(JaxnavError, ValueError):
    """A file or argument is missing, malformed or physically implausible.

    Parameters
    ----------
    message : what is wrong and how to fix it.
    path : the file concerned, if any (prefixed to the message).
    field : the column / variable / row concerned, if any.
    """

    def __init__(self, message: str, path: str | os.PathLike | None = None, field: str | None = None):
        self.path = None if path is None else str(path)
        self.field = field
        where = ""
        if self.path is not None:
            where += f"{self.path}: "
        if field is not None:
            where += f"[{field}] "
        super().__init__(where + message)


class FilterHealthError(JaxnavError, FloatingPointError):
    """A filter run produced a non-finite or non-positive-definite state at some step."""
