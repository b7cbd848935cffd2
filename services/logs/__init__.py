"""Recorded data: readers and writers of robot logs (CARMEN, ...)."""
