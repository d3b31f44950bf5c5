"""Silence C libraries that print on the process's stdout and stderr (PyBullet, on import and
on connect), so that the command's own output stays readable."""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys

_LIBC = ctypes.CDLL(None)


@contextlib.contextmanager
def quiet_output():
    """Point file descriptors 1 and 2 at /dev/null inside the block."""
    sys.stdout.flush()
    sys.stderr.flush()
    try:
        saved = [os.dup(1), os.dup(2)]
    except OSError:                      # no real descriptors (some runners): nothing to hide
        yield
        return
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            os.dup2(null.fileno(), 2)
            yield
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        _LIBC.fflush(None)               # C's buffers must empty into /dev/null, not later
        for fd, copy in zip((1, 2), saved):
            os.dup2(copy, fd)
            os.close(copy)
