"""Training and closed-loop evaluation: the one place where agent, sim and service meet (in one process)."""
