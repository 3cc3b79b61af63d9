"""What the node tests share: a ROS context of their own (the probe helper is support/spun.py)."""

from __future__ import annotations

import gc

import pytest
import rclpy


@pytest.fixture(autouse=True)
def _no_full_collection_walks_the_test_session():
    """Freeze what the session holds while a test runs, as run_node does for a node's process.

    A node test hosts force loops and readers in this process, beside everything pytest has
    built up (150,000 objects and more): a full garbage collection walked them for 100 to
    300 ms with the interpreter lock held, stopping a loop past its stale timeout. After the
    test the objects are unfrozen and collected: garbage kept frozen to the end (old tests'
    contexts and nodes among it) was all torn down at interpreter exit, and a run hung there.
    """
    gc.freeze()
    yield
    gc.unfreeze()
    gc.collect()


@pytest.fixture
def ros():
    """Give each test a context of its own, so its nodes never outlive it."""
    context = rclpy.context.Context()
    rclpy.init(context=context)
    yield context
    rclpy.try_shutdown(context=context)
