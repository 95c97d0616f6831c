"""tabow.models."""
