"""The benchmark suite. Its scripts run as modules from the repository root (``python -m benchmarks.run``)
so that they import each other and ``polysim`` without path changes."""
