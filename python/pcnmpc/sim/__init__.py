"""Simulation: the MuJoCo world, its MJCF, the marker textures and random scenes."""
