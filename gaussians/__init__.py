"""Gaussian avatars and objects: PLY / rig I/O, the Anny avatar, simulation particles, motions.

Importing this package imports only NumPy: ``anny``/``torch`` (avatar building), ``warp``/``scipy``
(particle filling, sampling) and ``plyfile`` (PLY I/O) are imported inside the functions that use them.
"""

from ._types import SH_C0, Avatar, AvatarParticles, GaussianCloud, ParticleKind, Rig
from .anny_avatar import build_anny_avatar
from .anny_walk import anny_walk_motion
from .bvh import BvhClip, read_bvh
from .motion import (
    KeyframedMotion,
    KickContact,
    Motion,
    forward_kinematics,
    joint_rotations,
    kick_contact,
    kick_contact_point,
    procedural_motion,
)
from .objects import make_box, make_sphere
from .particles import fill_avatar
from .ply import read_ply, write_ply
from .retarget import CMU_TO_ANNY_CMU_MB, SampledMotion, bvh_motion, retarget_bvh
from .rig_io import load_avatar, read_rig, save_avatar, write_rig
from .skinning import lbs_numpy

__all__ = [
    "SH_C0",
    "GaussianCloud",
    "Rig",
    "Avatar",
    "ParticleKind",
    "AvatarParticles",
    "write_ply",
    "read_ply",
    "write_rig",
    "read_rig",
    "save_avatar",
    "load_avatar",
    "build_anny_avatar",
    "fill_avatar",
    "make_sphere",
    "make_box",
    "lbs_numpy",
    "Motion",
    "KeyframedMotion",
    "forward_kinematics",
    "joint_rotations",
    "procedural_motion",
    "KickContact",
    "kick_contact",
    "kick_contact_point",
    "BvhClip",
    "read_bvh",
    "SampledMotion",
    "retarget_bvh",
    "bvh_motion",
    "CMU_TO_ANNY_CMU_MB",
    "anny_walk_motion",
]
