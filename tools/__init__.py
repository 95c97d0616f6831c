"""tabow.tools."""
