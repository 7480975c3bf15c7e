"""Simulator service: plays the YuMi, the cables and the camera (pybullet), with ground truth."""
