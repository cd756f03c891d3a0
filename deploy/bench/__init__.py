"""Benchmarks (`python -m deploy.bench.<name>`)."""
