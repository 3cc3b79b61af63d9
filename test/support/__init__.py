"""Helpers that tests share, importable as ``support.<module>`` in any test.

``pythonpath = test`` in setup.cfg's pytest section puts ``test/`` on the import path, so a
test writes ``from support.waiting import wait_for``, wherever it lives under test/, with no
path set-up of its own. Helpers go here, and not beside the tests that use them, so a module
name is never found only because pytest happened to put a test's folder on the path.

- ``waiting``: :func:`~support.waiting.wait_for`, polling with a deadline that bounds a hang.
- ``browser``: headless Chromium for page tests (skipped without it, failed under CI).
- ``spun``: a node under test spun beside a probe node that reads its diagnostics.
- ``suite_watch``: what the whole-suite tests share (a short protocol, the softgrip command,
  a watch on the motors).
- ``trial_bags``: a small trial bag written without ROS, for report and calibrate tests.
- ``clock_streams``: random device-time streams with known truth, for the clock mapper.
- ``package``: what setup.py declares (its console scripts), read without running it.

Fixtures stay in the conftest.py files (test/conftest.py, test/nodes/conftest.py): pytest finds
them there by itself.
"""
