"""Pictures of what the system saw and decided (pure: numpy images in, numpy images out)."""
