"""MAVSDK user scripts, in the style of MAVSDK's own examples; each is importable (`run(...)`)."""
