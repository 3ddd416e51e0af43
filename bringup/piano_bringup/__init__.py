"""Bringup, in-process trainer and the piano command line of the piano mover."""
