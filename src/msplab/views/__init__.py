"""Pictures of runs: the monitor page (fig. 4.9) and the 3-D animation (fig. 8.6)."""
