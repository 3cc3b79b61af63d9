"""Kernel names for the project's threads, so that a profile or ``top -H`` can tell them apart."""

from __future__ import annotations

import ctypes
import threading

PR_SET_NAME = 15   # linux/prctl.h


def name_os_thread() -> None:
    """Give the calling thread's kernel name the last part of its Python name.

    ``grasp_force_controller-loop`` becomes ``loop``: what ``top -H``, ``ps -L`` and the suite
    profile (bench/profile_suite.py) show beside the process, where Python 3.11 leaves every
    thread named after the program. The kernel keeps 15 bytes. Nothing happens off Linux.
    """
    short = threading.current_thread().name.rsplit('-', 1)[-1].encode()[:15]
    try:
        ctypes.CDLL(None).prctl(PR_SET_NAME, ctypes.c_char_p(short), 0, 0, 0)
    except (OSError, AttributeError):
        pass
