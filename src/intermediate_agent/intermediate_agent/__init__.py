"""Intermediate agent of the piano mover: joint action choice reconciling route and corners."""
