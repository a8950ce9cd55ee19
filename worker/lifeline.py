"""A work horse must not outlive its worker.

``SpawnWorker`` starts each horse as a separate process. When the worker is SIGKILLed the
horse would go on alone, finish the job, and race the retry that the reaper starts for the
same job: the job would end twice. On Linux the kernel can send the horse SIGKILL the
moment its parent dies (``PR_SET_PDEATHSIG``); elsewhere this is a no-op.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import signal
import sys

PR_SET_PDEATHSIG = 1


def die_with_parent(parent: int | None = None) -> bool:
    """Ask for SIGKILL when the parent process dies; ``True`` where the kernel agreed.

    ``parent`` is the pid the parent had when it started this process, where known: a
    parent that died before this call (while this one was still importing) is then noticed
    too; without it, only a death during the call is."""
    if not sys.platform.startswith("linux"):
        return False
    parent = os.getppid() if parent is None else parent
    libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    if libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) != 0:
        return False
    # The parent may have died before the call: then nobody would ever send the signal.
    if os.getppid() != parent:
        os.kill(os.getpid(), signal.SIGKILL)
    return True
