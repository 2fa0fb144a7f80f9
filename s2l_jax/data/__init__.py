"""Demonstration stores, loaders, sequence windows and normalizers."""
