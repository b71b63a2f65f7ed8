"""Helper programs for tests/test_realtime_jack.py (run as separate processes)."""
