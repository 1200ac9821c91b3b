"""Bin clearing: the station diagram with its planner, the trial records, and the rounds of a study."""
