"""Motions: the base types and forward kinematics, procedural motions, BVH and retargeting, joint naming, AMASS, Anny's walk."""
