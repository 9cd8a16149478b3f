"""Errors and the coercion of arrays at the core boundary: what every layer uses."""
