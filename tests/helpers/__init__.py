"""Shared test fixtures: extra truth sources and harnesses (importable: pyproject.toml puts tests/ on pytest's pythonpath)."""
