"""One thin entry point per DVC stage."""
