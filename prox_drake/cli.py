"""What every program shares: one wrapper that turns expected failures into one line and an
exit status, the same in every program.

Exit status (README, each program's ``--help``):

    0  everything asked for is done
    1  the run finished but some frames failed (each reported, with its reason; see the manifest)
    2  bad usage or input, or an OS error (output path is a file, unwritable, disk full, ...):
       one line ``error: ...`` on stderr, no traceback

Interruption (Ctrl-C) ends with 130 and one line; everything written so far stays complete.
"""

from __future__ import annotations

import errno
import os
import sys
from typing import Callable

EXIT_OK, EXIT_FAILED_FRAMES, EXIT_USAGE = 0, 1, 2

EXIT_CODES_EPILOG = """Exit status: 0 all done; 1 some frames failed (reported with reasons, recorded in the
manifest); 2 bad usage or input, or an OS error (one 'error: ...' line); 130 interrupted."""


def error_line(exc: BaseException) -> str:
    """One line naming the file and the problem (InputError already does; OSError: errno text
    and the path)."""
    if isinstance(exc, OSError) and not str(exc).startswith("error"):
        what = os.strerror(exc.errno) if exc.errno else (str(exc) or type(exc).__name__)
        if exc.errno == errno.ENOSPC:
            what += " (disk full: results written so far are complete; free space and rerun to continue)"
        # A rename's source is our temporary file: name only the destination the user gave.
        path = exc.filename2 if exc.filename2 is not None else exc.filename
        line = f"{path}: {what}" if path is not None else (str(exc) or what)
    else:
        line = str(exc) or type(exc).__name__
    return " ".join(line.split())  # one line, whatever the message held


def run_main(fn: Callable[[], int | None]) -> int:
    """Run ``fn()`` and return its exit status; ``InputError`` (a ``ValueError``), any other
    ``ValueError`` and ``OSError`` become ``error: <one line>`` on stderr and status 2."""
    try:
        code = fn()
    except (ValueError, OSError) as exc:  # InputError is a ValueError
        print(f"error: {error_line(exc)}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("interrupted: results written so far are complete; rerun the same command to continue",
              file=sys.stderr)
        return 130
    return EXIT_OK if code is None else int(code)
