"""The Planner (image -> joint targets), the pick-and-place routine and its log."""
