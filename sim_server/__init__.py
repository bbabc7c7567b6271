"""MuJoCo robot server: the simulated LWR IV+ plant and its scenarios (imports protocol only)."""
