"""Experiment entrypoints: `python -m experiments <command> --config ...`."""
