"""Robot side of the coverage system: the algorithm core and the agent node."""
