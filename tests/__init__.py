"""The test suite. A package, so that pytest imports tests/conftest.py as ``tests.conftest``
with the repository root on ``sys.path``: with ``tests/`` itself there instead, the folders
``tests/planner`` and ``tests/estimator`` would shadow the real packages as namespace packages."""
