"""Shared test data of the matcher tests: a synthetic 10 m x 8 m room, A1M8 beam angles, noisy
scans at a pose and random poses clear of the walls."""

from __future__ import annotations

import math

import numpy as np

from services.slam import synthetic as syn

ROOM = syn.room(10.0, 8.0, seed=3)
ANGLES = syn.a1m8_angles(600, seed=1)


def scan_points(pose, rng, noise=0.01) -> np.ndarray:
    """Valid returns (N, 2), robot frame, of a noisy scan of ROOM from ``pose``."""
    r = syn.noisy_scan(ROOM, pose, ANGLES, rng, noise_std_m=noise)
    v = r > 0
    return np.column_stack([r[v] * np.cos(ANGLES[v]), r[v] * np.sin(ANGLES[v])])


def clear_pose(rng, clearance=0.5) -> tuple[float, float, float]:
    """A random pose in ROOM at least ``clearance`` metres from every wall."""
    while True:
        pose = (rng.uniform(1.0, 9.0), rng.uniform(1.0, 7.0), rng.uniform(-math.pi, math.pi))
        if syn.cast(ROOM, *pose, np.linspace(-math.pi, math.pi, 90, endpoint=False)).min() > clearance:
            return pose
