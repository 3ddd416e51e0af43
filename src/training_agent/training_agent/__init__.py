"""Training agent of the piano mover: TD(0) learning of the route over the x-y grid."""
