"""agent — the paper's method as pure, clock-free code: partition (Alg. 1), length metric,
cost and control (eq. u), Algorithm 2, consensus; later the sans-I/O agent state machine."""
