"""The test suite. A package, so its root conftest is imported as ``tests.conftest`` with the
repository root on sys.path: ``tests/planner`` and the like never shadow the real packages."""
