"""Objects: spheres, boxes and capsules of Gaussians, and PLY objects."""
