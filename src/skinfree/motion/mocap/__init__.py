"""Package data: real motion-capture clips (``cmu/``) and built-in joint maps (``maps/``)."""
