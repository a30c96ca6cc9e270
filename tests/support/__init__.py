"""Test-only helpers (not part of the product), importable as `support` through pytest.ini's pythonpath,
grouped by what they stand in for: ros/ (ROS users and tools), instruments/ (the SCPI supply),
bags/ (recordings), and processes.py (the suite's executables started as processes)."""
