"""Shared fixtures. Keep tests fast and deterministic; figures go in benchmarks/."""
