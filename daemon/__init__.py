"""The eava daemon: the 1 kHz loop, its safety chain, timing and lifecycle."""
