"""Test-wide isolation: discovery stays on this machine, and each run claims its own domain.

Both variables are set at import time, before any test module imports rclpy, and are inherited
by every process a test starts (nodes, the colcon-built executables).
"""

from __future__ import annotations

import fcntl
import os
from pathlib import Path
import tempfile

from hypothesis import settings

DOMAIN_RANGE = range(20, 101)
_lock_handle = None


def claim_domain_id() -> int:
    """Claim a ROS domain id no other test run on this machine holds, by a held file lock."""
    global _lock_handle
    lock_dir = Path(tempfile.gettempdir()) / 'softgrip_ros-test-domains'
    lock_dir.mkdir(exist_ok=True)
    start = os.getpid() % len(DOMAIN_RANGE)
    for offset in range(len(DOMAIN_RANGE)):
        domain = DOMAIN_RANGE[(start + offset) % len(DOMAIN_RANGE)]
        handle = open(lock_dir / f'{domain}.lock', 'w')
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        _lock_handle = handle  # held until this process exits
        return domain
    raise RuntimeError('every ROS domain id in 20..100 is held by another test run')


os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
if 'SOFTGRIP_TEST_DOMAIN_ID' in os.environ:
    os.environ['ROS_DOMAIN_ID'] = os.environ['SOFTGRIP_TEST_DOMAIN_ID']
else:
    os.environ['ROS_DOMAIN_ID'] = str(claim_domain_id())

# No per-example deadline: that would be a wall-clock assertion on a shared, noisy machine.
# CI runs a fixed set of examples so that a red run can be reproduced; locally they vary.
settings.register_profile('default', deadline=None)
settings.register_profile('ci', deadline=None, derandomize=True, print_blob=True)
settings.load_profile('ci' if os.environ.get('CI') else 'default')
