"""hil.emt (see docs/)."""
