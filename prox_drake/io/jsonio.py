"""The one bounded JSON reader every input reader uses, and a file-size guard.

``json.loads`` recurses once per nesting level (a 100,000-deep ``[[[[...`` raises
``RecursionError``, not a decoding error), accepts ``NaN``/``Infinity`` (not JSON per
RFC 8259) and builds Python ints of any length (``10**400`` later overflows ``float``).
:func:`load_json` checks the size first, then the nesting depth with a vectorised bracket
scan over the raw bytes (no recursion, linear time), and only then decodes, rejecting
non-finite number literals.  Every failure is an :class:`~prox_drake.errors.InputError`
(or the subclass passed as ``error``) naming the file.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from prox_drake.errors import InputError

# Every JSON input of the PROX layout is small: a calibration or cam2world file is < 2 KB,
# an OpenPose file ~4 KB per person, a body-segment file < 100 KB.  16 MiB is >100x the
# largest legitimate file and still decodes in well under a second.
DEFAULT_MAX_BYTES = 16 * 1024 * 1024
# The deepest legitimate structure is 3 ({"view_mtx": [[...]]}, {"people": [{...: [...]}]}).
# 16 leaves room for extra metadata while staying far below Python's recursion limit (~1000).
DEFAULT_MAX_DEPTH = 16
# Decimal digits beyond which an integer literal overflows float64 (max ~1.8e308).
_MAX_INT_DIGITS = 308

_OPEN = np.zeros(256, dtype=np.int8)
_OPEN[[ord("["), ord("{")]] = 1
_OPEN[[ord("]"), ord("}")]] = -1


def check_file_size(path: str | os.PathLike, max_bytes: int, what: str, error: type[InputError] = InputError) -> int:
    """Size of ``path`` in bytes; ``error(path, ...)`` if it is missing, not a file or larger than ``max_bytes``."""
    path = Path(path)
    if not path.is_file():
        raise error(path, f"{what} not found")
    try:
        size = path.stat().st_size
    except OSError as exc:
        raise error(path, f"cannot read {what} ({exc})") from None
    if size > max_bytes:
        raise error(path, f"{what} is {size} bytes, more than the {max_bytes}-byte limit for this kind of file")
    return size


def json_depth(data: bytes) -> int:
    """Maximum nesting depth of brackets ``[ {`` outside string literals in UTF-8 JSON ``data``.

    Vectorised (numpy on the positions of quotes, backslashes and brackets), so it needs no
    recursion, is linear in the size and allocates little beyond one byte per input byte.
    A quote is escaped if an odd run of backslashes ends right before it; a bracket is inside
    a string if an odd number of unescaped quotes precede it.  ASCII bytes never occur inside
    multi-byte UTF-8 sequences, so scanning bytes is exact.  Unbalanced input (invalid JSON
    anyway) gives some depth; the decoder then reports the real syntax error.
    """
    b = np.frombuffer(data, dtype=np.uint8)
    quotes = np.flatnonzero(b == ord('"'))
    slashes = np.flatnonzero(b == ord("\\"))
    if len(quotes) and len(slashes):
        brk = np.flatnonzero(np.diff(slashes) != 1)
        starts = slashes[np.r_[0, brk + 1]]
        ends = slashes[np.r_[brk, len(slashes) - 1]]  # inclusive run ends
        k = np.minimum(np.searchsorted(ends, quotes - 1), len(ends) - 1)
        escaped = (ends[k] == quotes - 1) & ((ends[k] - starts[k] + 1) % 2 == 1)
        quotes = quotes[~escaped]
    step = _OPEN[b]
    brackets = np.flatnonzero(step)
    outside = np.searchsorted(quotes, brackets) % 2 == 0  # even number of quotes before it
    if not outside.any():
        return 0
    return int(max(0, np.cumsum(step[brackets[outside]], dtype=np.int64).max()))


def _reject_constant(token: str):
    raise ValueError(f"non-finite number {token} (not allowed in JSON)")


def _parse_int(token: str) -> int:
    if len(token.lstrip("-")) > _MAX_INT_DIGITS:
        raise ValueError(f"integer literal with {len(token)} digits is out of range")
    return int(token)


def _parse_float(token: str) -> float:
    value = float(token)
    if not math.isfinite(value):  # 1e400 -> inf
        raise ValueError(f"number {token[:40]} is out of the float64 range")
    return value


def load_json(
    path: str | os.PathLike,
    what: str = "JSON file",
    max_bytes: int = DEFAULT_MAX_BYTES,
    max_depth: int = DEFAULT_MAX_DEPTH,
    error: type[InputError] = InputError,
) -> Any:
    """Decode a UTF-8 JSON file with bounded size and nesting; all numbers finite.

    Args:
        path: the file.
        what: what the file is, for messages (``"keypoint file"``, ``"cam2world file"``).
        max_bytes: largest accepted file size.
        max_depth: deepest accepted bracket nesting (``[[1]]`` is 2).
        error: the InputError subclass to raise (SceneError for scene files).

    Returns:
        The decoded object (dict/list/str/float/int/bool/None).

    Raises:
        ``error(path, problem)`` for a missing/unreadable/oversized file, invalid UTF-8,
        nesting deeper than ``max_depth``, broken JSON, NaN/Infinity literals or numbers
        outside the float64 range.
    """
    path = Path(path)
    check_file_size(path, max_bytes, what, error)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise error(path, f"cannot read {what} ({exc})") from None
    if data.startswith(b"\xef\xbb\xbf"):  # UTF-8 byte-order mark, which some editors write
        data = data[3:]
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(path, f"not valid JSON (not UTF-8: {exc})") from None
    depth = json_depth(data)
    if depth > max_depth:
        raise error(path, f"not valid JSON here: nested {depth} levels deep (limit {max_depth})")
    try:
        return json.loads(text, parse_constant=_reject_constant, parse_int=_parse_int, parse_float=_parse_float)
    except RecursionError:  # cannot happen after the depth scan; kept so no input can escape as one
        raise error(path, "not valid JSON here: nested too deeply") from None
    except ValueError as exc:  # JSONDecodeError and the hooks' errors
        raise error(path, f"not valid JSON ({exc})") from None
