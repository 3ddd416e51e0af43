"""Robot driver: the simulator's place in the graph, robots behind standard interfaces."""
