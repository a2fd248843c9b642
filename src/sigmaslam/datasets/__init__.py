"""Scan datasets: readers and writers (3DTK uos, trajectories, point folders) and the synthetic campus."""
