"""Avatars: Anny, SMPL-X, PLY + template (given or fitted), rig files, appearance, body regions."""
