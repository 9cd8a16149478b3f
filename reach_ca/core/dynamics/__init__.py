"""Dynamics: linear models, the nonlinear quadrotor and its flight controller, input levels."""
