"""Process-wide settings made when jaxgran is imported, before JAX's CPU backend exists:
the CPU cores (`threads`) and the persistent compilation cache (`compile_cache`)."""
