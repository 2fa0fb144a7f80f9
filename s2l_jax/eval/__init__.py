"""Batched policy evaluation."""
