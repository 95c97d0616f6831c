"""tabow.engine."""
