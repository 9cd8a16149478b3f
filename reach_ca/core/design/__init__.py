"""Design: the convex program, separating directions, the designer, the verifier, static constraints, model validity."""
