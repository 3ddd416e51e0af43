"""Corner learning agents of the piano mover: Q-learning of obstacle avoidance."""
