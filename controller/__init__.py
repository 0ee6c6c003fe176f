"""Flight-control laws (plain Python) and their Python-FMU wrappers."""
