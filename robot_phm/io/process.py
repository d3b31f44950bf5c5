"""Process plumbing: silence C libraries that print on stdout and stderr (PyBullet, on import
and on connect), and end a launched node when its launcher goes."""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys
import threading
import time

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


# The launcher names itself here; a node started by it asks the kernel to end it when the
# launcher goes, however the launcher goes (even SIGKILL, which no handler sees).
PARENT_ENV = "ROBOT_PHM_PARENT_PID"
_PR_SET_PDEATHSIG = 1
# After the launcher is gone a node has this long (s) to shut down on its SIGTERM; then it exits.
ORPHAN_GRACE = 5.0


def die_with_parent(signum: int = 15, *, grace: float = ORPHAN_GRACE) -> None:
    """End this process with `signum` (default SIGTERM) when the launcher that started it exits.

    Acts only when the environment names the parent (PARENT_ENV); if the parent is already gone
    (it died before this line ran), exit at once. The signal lets the node shut down cleanly,
    but a node busy in a callback, or one whose signal handler only requests a shutdown that
    never comes, would outlive the launcher; a watchdog thread therefore ends the process
    `grace` s after the parent has gone, whatever the node is doing.
    """
    expected = os.environ.get(PARENT_ENV)
    if not expected or not sys.platform.startswith("linux"):
        return
    if _LIBC.prctl(_PR_SET_PDEATHSIG, signum, 0, 0, 0) != 0:
        return
    if str(os.getppid()) != expected:
        os._exit(128 + signum)

    def watch():
        while str(os.getppid()) == expected:
            time.sleep(0.25)
        time.sleep(grace)
        os._exit(128 + signum)

    threading.Thread(target=watch, name="die-with-parent", daemon=True).start()


def single_blas_thread() -> None:
    """Limit BLAS and OpenMP to one thread in this process (the nodes' and the CLI's).

    The project's matrices are small (hundreds of parameters): BLAS threads only add overhead,
    and OpenBLAS's idle threads spin, taking the cores that the camera and the other nodes of a
    cell computer need (measured: 13.8 core-s for a monitor test with one other core busy,
    8.0 with one thread). Child processes inherit the limit through the environment."""
    from threadpoolctl import threadpool_limits

    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    threadpool_limits(limits=1)
