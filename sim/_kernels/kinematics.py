"""Kernels of the kinematic driver (``sim.kinematics``): per-bone Kabsch, incremental target pose,
linear blend skinning, kinematic velocities per frame and per substep.

Joint indices are global over all avatars (each avatar's joints offset by its first joint).
Transforms are 4x4 world-from-canonical matrices [m].
"""

from __future__ import annotations

import warp as wp

wp.set_module_options({"enable_backward": False})


@wp.kernel
def bone_sums(
    x: wp.array(dtype=wp.vec3),
    bone_particle: wp.array(dtype=int),
    bone_joint: wp.array(dtype=int),
    sums: wp.array(dtype=wp.vec3),
):
    """Sum current positions of bone particles per joint (for the centroids)."""
    b = wp.tid()
    wp.atomic_add(sums, bone_joint[b], x[bone_particle[b]])


@wp.kernel
def bone_covariance(
    x: wp.array(dtype=wp.vec3),
    bone_particle: wp.array(dtype=int),
    bone_joint: wp.array(dtype=int),
    bone_canonical: wp.array(dtype=wp.vec3),
    canonical_centroid: wp.array(dtype=wp.vec3),
    sums: wp.array(dtype=wp.vec3),
    counts: wp.array(dtype=int),
    covariance: wp.array(dtype=wp.mat33),
):
    """Cross-covariance ``H_j = sum (a - a_mean)(b - b_mean)^T`` of canonical ``a``, current ``b``."""
    bi = wp.tid()
    j = bone_joint[bi]
    b_mean = sums[j] / float(counts[j])
    a = bone_canonical[bi] - canonical_centroid[j]
    b = x[bone_particle[bi]] - b_mean
    wp.atomic_add(covariance, j, wp.outer(a, b))


@wp.func
def rotation_part(T: wp.mat44) -> wp.mat33:
    """The upper-left 3x3 block of a 4x4 transform."""
    return wp.mat33(T[0, 0], T[0, 1], T[0, 2], T[1, 0], T[1, 1], T[1, 2], T[2, 0], T[2, 1], T[2, 2])


@wp.func
def rigid(R: wp.mat33, t: wp.vec3) -> wp.mat44:
    return wp.mat44(
        R[0, 0], R[0, 1], R[0, 2], t[0],
        R[1, 0], R[1, 1], R[1, 2], t[1],
        R[2, 0], R[2, 1], R[2, 2], t[2],
        0.0, 0.0, 0.0, 1.0,
    )


@wp.func
def rigid_inverse(T: wp.mat44) -> wp.mat44:
    R = rotation_part(T)
    Rt = wp.transpose(R)
    t = wp.vec3(T[0, 3], T[1, 3], T[2, 3])
    return rigid(Rt, -(Rt * t))


@wp.func
def rotation_angle(R: wp.mat33) -> float:
    """Angle of a rotation matrix [rad], robust near 0 and pi."""
    c = wp.clamp(0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0), -1.0, 1.0)
    s = 0.5 * wp.length(wp.vec3(R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]))
    return wp.atan2(s, c)


@wp.kernel
def kabsch_solve(
    covariance: wp.array(dtype=wp.mat33),
    sums: wp.array(dtype=wp.vec3),
    counts: wp.array(dtype=int),
    canonical_centroid: wp.array(dtype=wp.vec3),
    commanded: wp.array(dtype=wp.mat44),
    max_deviation_rad: float,
    estimated: wp.array(dtype=wp.mat44),
):
    """Per joint with >= 3 bone particles: the rotation minimising ``sum |R a - b|^2`` and its translation.

    With Warp's SVD (``det U = det V = +1``, sign carried by the last singular value) the
    reflection-corrected Kabsch rotation is ``V U^T``. If ``max_deviation_rad > 0`` the rotation may
    differ from the one commanded for this frame (``commanded[j]``, the previous frame's target) by at
    most that angle: a bone whose particles were scattered by an impact cannot flip in one frame.
    The translation keeps the bone particles' centroid where it is.
    """
    j = wp.tid()
    if counts[j] >= 3:
        U = wp.mat33()
        s = wp.vec3()
        V = wp.mat33()
        wp.svd3(covariance[j], U, s, V)
        R = V * wp.transpose(U)
        if max_deviation_rad > 0.0:
            C = commanded[j]
            Rc = rotation_part(C)
            relative = wp.transpose(Rc) * R
            angle = rotation_angle(relative)
            if angle > max_deviation_rad:
                q = wp.quat_from_matrix(relative)
                R = Rc * wp.quat_to_matrix(wp.quat_slerp(wp.quat_identity(), q, max_deviation_rad / angle))
        b_mean = sums[j] / float(counts[j])
        estimated[j] = rigid(R, b_mean - R * canonical_centroid[j])


@wp.func
def connected_pose(
    cur: wp.mat44,
    j: int,
    parent: int,
    count: int,
    chain: wp.array(dtype=wp.mat44),
    heads: wp.array(dtype=wp.vec3),
    attach_to_parent: int,
    target: wp.array2d(dtype=wp.mat44),
    frame: int,
) -> wp.mat44:
    """Joint ``j``'s transform in a skeleton ``chain`` whose parents are done: a joint with fewer than 3
    bone particles takes its target pose relative to its parent's; with ``attach_to_parent`` a child keeps
    its rotation, its pivot (canonical head) put where the parent's transform carries it."""
    if count < 3:
        if parent < 0:
            return target[frame, j]
        return chain[parent] * rigid_inverse(target[frame, parent]) * target[frame, j]
    if parent >= 0 and attach_to_parent != 0:
        R = rotation_part(cur)
        pivot = wp.transform_point(chain[parent], heads[j])
        return rigid(R, pivot - R * heads[j])
    return cur


@wp.kernel
def next_pose(
    estimated: wp.array(dtype=wp.mat44),
    counts: wp.array(dtype=int),
    parents: wp.array(dtype=int),
    heads: wp.array(dtype=wp.vec3),
    attach_to_parent: int,
    tracking_gain: wp.array(dtype=float),
    target: wp.array2d(dtype=wp.mat44),
    frame: int,
    num_joints: int,
    current: wp.array(dtype=wp.mat44),
    tracked: wp.array(dtype=wp.mat44),
    following: wp.array(dtype=wp.mat44),
):
    """One thread walks the joints in topological order.

    ``current[j]``: the recovered skeleton: the Kabsch estimate of joint ``j``, or for a joint without
    bone particles its target pose relative to its parent's (``connected_pose``, which with
    ``attach_to_parent`` also keeps the skeleton connected). ``following[j] = tracked[j] @
    target_t[j]^-1 @ target_t+1[j]``: the target's incremental transform applied in the joint's
    canonical frame to ``tracked``, which is ``current`` except where the joint's ``tracking_gain[j]``
    (g, one per joint, so each avatar has its own) is > 0: each estimated rotation is first turned the
    fraction g of the way back to the target's (slerp), and the root's translation likewise, then
    connected the same way. The frame's kinematic velocity carries
    the particles from ``current`` to ``following``, so it holds the pull back too: the skeleton's
    deviation from the target pose decays by (1 - g) per frame, like a muscle that pulls the body
    back to its pose (g = 0: ``tracked == current``, every deviation kept, as in the paper).
    """
    for j in range(num_joints):
        est = estimated[j]
        parent = parents[j]
        current[j] = connected_pose(est, j, parent, counts[j], current, heads, attach_to_parent, target, frame)
        trk = est
        g = tracking_gain[j]
        if counts[j] >= 3 and g > 0.0:
            T = target[frame, j]
            Rt = rotation_part(T)
            Re = rotation_part(est)
            q = wp.quat_from_matrix(wp.transpose(Re) * Rt)
            R = Re * wp.quat_to_matrix(wp.quat_slerp(wp.quat_identity(), q, g))
            # keep the bone particles' centroid's image consistent: rotate about the joint's pivot
            pivot = wp.transform_point(est, heads[j])
            if parent < 0:
                pivot = pivot + g * (wp.transform_point(T, heads[j]) - pivot)
            trk = rigid(R, pivot - R * heads[j])
        trk = connected_pose(trk, j, parent, counts[j], tracked, heads, attach_to_parent, target, frame)
        tracked[j] = trk
        following[j] = trk * rigid_inverse(target[frame, j]) * target[frame + 1, j]


@wp.func
def blend(
    transforms: wp.array(dtype=wp.mat44),
    skin_indices: wp.array2d(dtype=int),
    skin_weights: wp.array2d(dtype=float),
    p: int,
    point: wp.vec3,
) -> wp.vec3:
    out = wp.vec3()
    for k in range(skin_indices.shape[1]):
        out += skin_weights[p, k] * wp.transform_point(transforms[skin_indices[p, k]], point)
    return out


@wp.kernel
def lbs(
    transforms: wp.array(dtype=wp.mat44),
    canonical: wp.array(dtype=wp.vec3),
    skin_indices: wp.array2d(dtype=int),
    skin_weights: wp.array2d(dtype=float),
    out: wp.array(dtype=wp.vec3),
):
    """Linear blend skinning: ``out[p] = sum_k w_pk transforms[idx_pk] @ canonical[p]``."""
    p = wp.tid()
    out[p] = blend(transforms, skin_indices, skin_weights, p, canonical[p])


@wp.func
def driven_velocity(v: wp.vec3, vk_old: wp.vec3, vk_new: wp.vec3, scale: float, damping: float) -> wp.vec3:
    """A driven particle's velocity after its commanded velocity changes from ``vk_old`` to ``vk_new``:
    the physical response ``v - vk_old`` kept (less the fraction ``damping``), plus ``scale`` of the change."""
    return vk_old + (1.0 - damping) * (v - vk_old) + scale * (vk_new - vk_old)


@wp.kernel
def kinematic_velocity_update(
    current: wp.array(dtype=wp.mat44),
    following: wp.array(dtype=wp.mat44),
    driven_particle: wp.array(dtype=int),
    canonical: wp.array(dtype=wp.vec3),
    skin_indices: wp.array2d(dtype=int),
    skin_weights: wp.array2d(dtype=float),
    pose_recovery_alpha: wp.array(dtype=float),
    kinematic_scale: wp.array(dtype=float),
    response_damping: wp.array(dtype=float),
    inv_frame_dt: float,
    x: wp.array(dtype=wp.vec3),
    v: wp.array(dtype=wp.vec3),
    kinematic_velocity: wp.array(dtype=wp.vec3),
    recovery_velocity: wp.array(dtype=wp.vec3),
    analytic_gradient: int,
    kinematic_C: wp.array(dtype=wp.mat33),
    C: wp.array(dtype=wp.mat33),
):
    """``v_k = (x_next - (1 - a) x_kin,now - a x_sim,now) / frame_dt``; ``v += s (v_k,new - v_k,old)``.

    With ``analytic_gradient`` also ``kinematic_C[p] = (sum_k w_pk R(D_k) - I) / frame_dt``, the gradient of the
    skinned motion at the particle with the weights held fixed: ``D_k`` is bone k's transform over the frame
    (``following @ current^-1``), ``R`` its linear part (``SolverOptions.kinematic_gradient="analytic"``); the
    particle's affine velocity ``C`` takes the change of that gradient as ``v`` takes the change of ``v_k``.

    ``a`` is per driven particle (e.g. 1 for bone particles: they return onto their bone's rigid fit).
    ``s = kinematic_scale`` (1 - attenuation) weakens the drive of a region (the paper's soft belly):
    its particles get only ``s`` of the commanded change of velocity, while ``kinematic_velocity``
    (what the kinematic grid sees) keeps the full commanded motion. The lag then shows up as
    ``grad v != grad v_k`` in the decoupled F update, i.e. as elastic stress that pulls the region
    along with its neighbours. ``recovery_velocity[d]`` receives the pose-recovery part
    ``a (x_kin,now - x_sim,now) / frame_dt`` (held over the frame by the per-substep interpolation).
    ``response_damping[d]`` (b in [0, 1), per driven particle: each avatar its own) removes that fraction
    of the physical response ``v - v_k,old`` first: with b = 0 (the paper) a response persists until
    stress undoes it.
    """
    d = wp.tid()
    p = driven_particle[d]
    x_now = blend(current, skin_indices, skin_weights, d, canonical[d])
    x_next = blend(following, skin_indices, skin_weights, d, canonical[d])
    a = pose_recovery_alpha[d]
    vk = (x_next - (1.0 - a) * x_now - a * x[p]) * inv_frame_dt
    v[p] = driven_velocity(v[p], kinematic_velocity[p], vk, kinematic_scale[d], response_damping[d])
    kinematic_velocity[p] = vk
    recovery_velocity[d] = (a * inv_frame_dt) * (x_now - x[p])
    if analytic_gradient != 0:
        identity = wp.identity(n=3, dtype=float)
        G = wp.mat33()
        for k in range(skin_indices.shape[1]):
            b = skin_indices[d, k]
            G += skin_weights[d, k] * rotation_part(following[b] * rigid_inverse(current[b]))
        A = (G - identity) * inv_frame_dt
        # The affine velocity C changes with the command as v does (``driven_velocity``): from the old chord's
        # gradient at the frame's end, A_old (I + frame_dt A_old)^-1 (``g2p``), to the new one's at its start.
        A_old = kinematic_C[p]
        end_old = A_old * wp.inverse(identity + A_old / inv_frame_dt)
        C[p] = C[p] + kinematic_scale[d] * (A - end_old)
        kinematic_C[p] = A


@wp.func
def partial_increment(D: wp.mat44, pivot: wp.vec3, s: float) -> wp.mat44:
    """The fraction ``s`` in [0, 1] of the rigid increment ``D``: its rotation slerped about ``pivot``,
    the pivot's image moved on the straight line from ``pivot`` to ``D pivot``. ``s = 1`` gives ``D``;
    a rotation about ``pivot`` is followed along its arc."""
    q = wp.quat_from_matrix(rotation_part(D))
    R = wp.quat_to_matrix(wp.quat_slerp(wp.quat_identity(), q, s))
    moved = pivot + s * (wp.transform_point(D, pivot) - pivot)
    return rigid(R, moved - R * pivot)


@wp.kernel
def interpolate_transforms(
    current: wp.array(dtype=wp.mat44),
    following: wp.array(dtype=wp.mat44),
    parents: wp.array(dtype=int),
    pivots: wp.array(dtype=wp.vec3),
    num_joints: int,
    s0: float,
    s1: float,
    out0: wp.array(dtype=wp.mat44),
    out1: wp.array(dtype=wp.mat44),
):
    """Each joint's transform at fractions ``s0`` and ``s1`` of the frame (one thread walks the
    joints in topological order, like ``next_pose``).

    A root moves by ``current @ partial_increment(current^-1 @ following, pivot, s)``. A child
    composes its parent's interpolated transform with its own local (parent-relative) motion,
    ``A = current_p^-1 current_j`` at the frame's start and ``B = following_p^-1 following_j`` at its
    end, interpolated about its pivot: ``T_j(s) = T_p(s) @ A @ partial_increment(A^-1 B, pivot_j, s)``.
    So a joint rotating about its head while its parent turns follows both arcs, and ``s = 0`` and
    ``s = 1`` give ``current`` and ``following`` exactly.
    """
    for j in range(num_joints):
        parent = parents[j]
        cur = current[j]
        if parent < 0:
            D = rigid_inverse(cur) * following[j]
            out0[j] = cur * partial_increment(D, pivots[j], s0)
            out1[j] = cur * partial_increment(D, pivots[j], s1)
        else:
            A = rigid_inverse(current[parent]) * cur
            B = rigid_inverse(following[parent]) * following[j]
            D = rigid_inverse(A) * B
            out0[j] = out0[parent] * A * partial_increment(D, pivots[j], s0)
            out1[j] = out1[parent] * A * partial_increment(D, pivots[j], s1)


@wp.kernel
def kinematic_velocity_substep(
    start: wp.array(dtype=wp.mat44),
    end: wp.array(dtype=wp.mat44),
    driven_particle: wp.array(dtype=int),
    canonical: wp.array(dtype=wp.vec3),
    skin_indices: wp.array2d(dtype=int),
    skin_weights: wp.array2d(dtype=float),
    kinematic_scale: wp.array(dtype=float),
    recovery_velocity: wp.array(dtype=wp.vec3),
    inv_dt: float,
    v: wp.array(dtype=wp.vec3),
    kinematic_velocity: wp.array(dtype=wp.vec3),
):
    """Per-substep ``v_k = (LBS(end) - LBS(start)) / dt + recovery``; ``v += s (v_k,new - v_k,old)``
    (``s = kinematic_scale``, see ``kinematic_velocity_update``)."""
    d = wp.tid()
    p = driven_particle[d]
    x0 = blend(start, skin_indices, skin_weights, d, canonical[d])
    x1 = blend(end, skin_indices, skin_weights, d, canonical[d])
    vk = inv_dt * (x1 - x0) + recovery_velocity[d]
    v[p] = driven_velocity(v[p], kinematic_velocity[p], vk, kinematic_scale[d], 0.0)
    kinematic_velocity[p] = vk
