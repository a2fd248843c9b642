"""SLAM over a growing state: the state layout, the engine (motion, observation, augmentation),
data association and the models (2D points, 3D planes)."""
