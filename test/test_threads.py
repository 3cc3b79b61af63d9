"""Kernel thread names: what top -H and the suite profile show for each of our threads."""

from __future__ import annotations

import sys
import threading

from softgrip_ros.threads import name_os_thread


def test_a_thread_takes_the_last_part_of_its_python_name_cut_to_15_bytes():
    seen: list[str] = []

    def run() -> None:
        name_os_thread()
        if sys.platform.startswith('linux'):
            with open(f'/proc/self/task/{threading.get_native_id()}/comm') as comm:
                seen.append(comm.read().strip())
        else:
            seen.append('')
    for name, expected in (('grasp_force_controller-loop', 'loop'),
                           ('a_very_long_thread_name_indeed', 'a_very_long_thr')):
        thread = threading.Thread(target=run, name=name)
        thread.start()
        thread.join()
        assert seen[-1] == (expected if sys.platform.startswith('linux') else '')
