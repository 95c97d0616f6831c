"""tabow.streamer."""
