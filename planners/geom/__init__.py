"""Geometry: rotations, shape types and their collision geometry, distances between shapes at given poses."""
