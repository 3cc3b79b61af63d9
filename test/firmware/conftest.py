"""The firmware tests run our nodes as the node tests do: the same ROS context per test."""

from nodes.conftest import _no_full_collection_walks_the_test_session, ros  # noqa: F401
