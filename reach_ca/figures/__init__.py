"""Figures, on the core only."""
