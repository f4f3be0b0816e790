"""The NLP solver: augmented Lagrangian with Gauss-Newton steps, and its compiled inner step."""
