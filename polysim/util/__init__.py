"""Small helpers every layer may use: atomic file writes, wall-clock deadlines, progress reporting."""
