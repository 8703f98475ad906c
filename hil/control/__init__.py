"""hil.control (see docs/)."""
