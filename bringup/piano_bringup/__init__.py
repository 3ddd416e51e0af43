"""Bringup of the piano mover: the piano command line, the node graph runner and launcher, faults and
recording (the training library is piano_training)."""
