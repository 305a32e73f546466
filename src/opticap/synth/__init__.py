"""Synthetic world with ground truth."""
