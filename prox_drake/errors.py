"""Errors raised for bad input.

Every error about user input names the offending file and says what is wrong, so that
programs can print one clear line instead of a traceback.
"""

from __future__ import annotations

import os


class InputError(ValueError):
    """Bad or missing input data.

    Attributes:
        path: the file (or directory) the problem is in, or None.
        problem: a short human-readable description of what is wrong.
    """

    def __init__(self, path: str | os.PathLike | None, problem: str):
        self.path = None if path is None else os.fspath(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}" if self.path else problem)


class ModelFileError(InputError):
    """A body-model file is missing, truncated or has wrong array shapes."""


class SceneError(InputError):
    """A scene mesh or SDF file is unusable."""


class NoPersonError(InputError):
    """A keypoint file holds no usable detected person."""


class LockedError(InputError):
    """Another process holds the lock of an output folder (two runs must not fit the same frames)."""
