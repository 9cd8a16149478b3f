"""Sets: ellipsoids and sums of ellipsoids, by their support functions."""
