"""The simulator: the MJCF built from a card, its meshes, per-insertion variation, the
MuJoCo physics and offscreen rendering.  Knows nothing of controllers or workflows."""
