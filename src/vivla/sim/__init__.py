"""LIBERO simulation: config, environment factory, worker processes, demonstrator."""
