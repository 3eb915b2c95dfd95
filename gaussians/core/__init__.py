"""Core types and I/O: Gaussian clouds, rigs, avatars, PLY, SH rotation, geometry, skinning."""
