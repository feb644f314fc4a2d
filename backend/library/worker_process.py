"""Worker processes that end with their parent. Every process pool of ours (episode recording, cache builds,
closed-loop rollouts) starts its workers with ``die_with_parent``, and the pipeline its child commands:

    ProcessPoolExecutor(2, mp_context=get_context("spawn"), initializer=die_with_parent)

A pool's workers outlive a parent killed by a signal (its ``with`` block never exits): a SIGTERM'd ``policy train``
left its two cache workers decoding on their own at 60 % and 30 % of a core, minutes after it was gone.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys

PR_SET_PDEATHSIG = 1


def die_with_parent() -> None:
    """Linux: this process gets SIGTERM when its parent ends (prctl ``PR_SET_PDEATHSIG``); one whose parent is
    already gone exits now (a pool worker knows its parent's pid from multiprocessing; a child forked for exec
    compares with the parent it had just before the prctl). Elsewhere it does nothing."""
    import multiprocessing

    if not sys.platform.startswith("linux"):
        return
    spawner = multiprocessing.parent_process()
    parent = spawner.pid if spawner is not None else os.getppid()
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except (OSError, AttributeError):
        return
    if os.getppid() != parent:  # the parent ended before the prctl: no signal will come
        os._exit(1)


__all__ = ["die_with_parent"]
