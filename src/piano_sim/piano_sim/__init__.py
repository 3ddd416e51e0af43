"""Simulator of the piano mover's world: rigid rectangle physics, swept collision, corner range sensors."""
