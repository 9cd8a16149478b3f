"""Tubes: control tubes, reachable tubes and their support functions, tracks and intruder prediction."""
