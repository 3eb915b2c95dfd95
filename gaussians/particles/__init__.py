"""Simulation particles: interior filling from a mesh or the Gaussians, bone particles and meshes, surface sampling."""
