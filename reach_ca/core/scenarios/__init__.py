"""Scenarios as data: scenario and fleet files, and the offline design of one scenario."""
