"""Fuzzing every input boundary of seod (issue 13). `python -m tests.fuzz` (make fuzz) runs the long
campaign; tests/test_fuzz_boundaries.py runs a short one and hypothesis properties in `make test`."""
