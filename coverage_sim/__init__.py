"""World side of the coverage system: plant, simulator, recorder, runner and analysis."""
