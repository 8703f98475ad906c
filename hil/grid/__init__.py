"""hil.grid (see docs/)."""
