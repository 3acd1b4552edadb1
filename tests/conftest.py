"""Plugins of the whole suite: ``tests.stall_reruns`` (a test reruns only for a measured
machine stall, and every rerun is reported) and pytest's ``pytester``, which its own test uses."""

pytest_plugins = ["tests.stall_reruns", "pytester"]
