"""Gaussian avatars and objects: PLY / rig I/O, the Anny avatar, simulation particles, motions.

Importing this package imports only NumPy: ``anny``/``torch`` (avatar building), ``warp``/``scipy``
(particle filling, sampling) and ``plyfile`` (PLY I/O) are imported inside the functions that use them.
"""

from gaussians.avatars.anny import build_anny_avatar
from gaussians.avatars.canonical_pose import POSE_HYPOTHESES, RebasedMotion, hypothesis_rotations, posed_rig, rebase_motion
from gaussians.avatars.ply_template import (
    Template,
    build_ply_avatar,
    read_template,
    transfer_weights,
    transform_cloud,
    write_template,
)
from gaussians.avatars.rig_io import load_avatar, read_rig, save_avatar, write_rig
from gaussians.avatars.smplx import SMPL_JOINT_NAMES, SMPLX_JOINT_NAMES, build_smplx_avatar, read_body_model
from gaussians.avatars.splat_frame import NotAHumanError, SplatFrame, detect_frame
from gaussians.avatars.template_fit import FitError, FitOptions, TemplateFit, fit_template
from gaussians.core.geometry import frames_from_normals, triangle_areas
from gaussians.core.ply import read_ply, write_ply
from gaussians.core.sh_rotation import rotate_sh
from gaussians.core.skinning import lbs_numpy
from gaussians.core.types import SH_C0, Avatar, AvatarParticles, GaussianCloud, ParticleKind, Rig
from gaussians.motion.amass import AmassClip, amass_motion, read_amass
from gaussians.motion.anny_walk import anny_walk_motion
from gaussians.motion.base import (
    KeyframedMotion,
    KickContact,
    Motion,
    forward_kinematics,
    joint_rotations,
    kick_contact,
    kick_contact_point,
)
from gaussians.motion.bvh import BvhClip, read_bvh
from gaussians.motion.joint_matching import JointMatch, match_joints
from gaussians.motion.procedural import procedural_motion
from gaussians.motion.retarget import CMU_TO_ANNY_CMU_MB, SampledMotion, bvh_motion, retarget_bvh
from gaussians.objects.ply_object import load_ply_object, object_from_cloud, ply_object_cloud
from gaussians.objects.primitives import euler_xyz_matrix, make_box, make_capsule, make_sphere
from gaussians.particles.avatar_fill import fill_avatar
from gaussians.particles.bone_meshes import bone_mesh_particles, read_bone_meshes, voxel_downsample
from gaussians.particles.gaussian_fill import GaussianFill, fill_from_gaussians

__all__ = [
    "frames_from_normals",
    "triangle_areas",
    "JointMatch",
    "match_joints",
    "POSE_HYPOTHESES",
    "RebasedMotion",
    "hypothesis_rotations",
    "posed_rig",
    "rebase_motion",
    "NotAHumanError",
    "SplatFrame",
    "detect_frame",
    "FitError",
    "FitOptions",
    "TemplateFit",
    "fit_template",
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
    "GaussianFill",
    "fill_from_gaussians",
    "Template",
    "read_template",
    "write_template",
    "transfer_weights",
    "transform_cloud",
    "build_ply_avatar",
    "read_bone_meshes",
    "bone_mesh_particles",
    "voxel_downsample",
    "make_sphere",
    "make_box",
    "make_capsule",
    "euler_xyz_matrix",
    "load_ply_object",
    "ply_object_cloud",
    "object_from_cloud",
    "rotate_sh",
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
    "build_smplx_avatar",
    "read_body_model",
    "SMPLX_JOINT_NAMES",
    "SMPL_JOINT_NAMES",
    "AmassClip",
    "read_amass",
    "amass_motion",
]
