"""The articulated metaball body model (paper §1, §3): numpy and numba, no ROS.

Public API (everything the fitter, the nodes and the tools use)::

    from bodyfit_ros.model import default_body, StateLayout, ...

    body = default_body()                     # BodyModel, immutable
    body.dof_names      (n_dof,)  root_tx, root_ty, root_tz, root_yaw, root_pitch,
    root_roll, then the joints (= JointState/URDF names)
    body.lower, body.upper (n_dof,)  anatomical intervals (rad; m for root_t*)
    body.part_names     (B,)      pelvis, torso, head, l_upper_arm, ... r_foot
    body.n_dof, body.n_parts, body.n_shape (= 2 B), body.n_metaballs
    body.threshold      T of eq. 3 (exp(-2) for the default body)
    body.cutoff_d       metaballs with d_i >= cutoff_d contribute exactly 0 (eq. 6 shifted
    by exp(-2 cutoff_d) so F is continuous)
    body.default_shape() -> (n_shape,) ones      body.rest_pose() -> (n_dof,) zeros
    body.check_pose(p), body.check_poses(P), body.check_shape(s)  -> validated arrays

    body.evaluate(points (N,3), pose (n_dof,), shape (n_shape,),
                  want_grad_x=True, want_jac_pose=True, want_jac_shape=True)
        -> FieldResult(F (N,), dF_dx (N,3), dF_dpose (N,n_dof), dF_dshape (N,n_shape))
           (C-contiguous; the field kernel is compiled at import, see field_kernel.py)
    body.field(points, pose, shape) -> F (N,)
    body.keypoints(pose, shape, jac=False)
        -> KeypointResult(positions (15,3), d_dpose (15,3,n_dof), d_dshape (15,3,n_shape))
    body.keypoints_batch(poses (F,n_dof), shape) -> (F,15,3)
    body.forward_kinematics(pose or poses, shape) -> R (..,n_dof,3,3), t (..,n_dof,3)
    body.joint_frames(pose, shape) -> Frames(names, R, t, part_R, part_t)
    body.metaball_ellipsoids(pose, shape) -> Ellipsoids(part, centres, rotations, radii)
    body.segment_lengths(shape) -> {segment name of keypoints.SEGMENTS: metres}
    body.part_scales(shape) -> (B,3) per-axis scale of each part

    body.layout         BodyLayout: the part tree, metaballs, scaled offsets, keypoint
    sources and chains as read-only index arrays (see layout.py)

    StateLayout.of(body, n_frames=1, free_shape=False): the fitter's vector of unknowns
    [pose_0 .. pose_{F-1} | shape if free] (eq. 1): .size, .lower, .upper, .pack(poses,
    shape), .pose(x, f), .poses(x), .shape(x, held), .pose_slice(f), .shape_slice;
    SHAPE_LOWER, SHAPE_UPPER bounds of every shape coefficient (see state.py)

    save_body(path, body, shape=None), load_body(path) -> (body, shape|None)   (YAML)
    to_urdf(body, shape=None, robot_name=..., root_link=...) -> str, write_urdf(...)
    skin_mesh(body, shape=None, pose=None, spacing_m=0.01) -> (vertices, faces)
    write_ply(path, vertices, faces), read_ply(path), mesh_report(faces, n_vertices)
    to_bvh(body, shape, poses (F,n_dof), frame_time_s) -> str, write_bvh(path, ...)
                                                      (motion.bvh, Y-up, one joint per part)

    bodyfit_ros.model.rotations: rpy_to_matrix, matrix_to_rpy, axis_angle_matrix,
    matrix_to_quaternion (x, y, z, w: for Marker.pose), quaternion_to_matrix, skew

    A different cut-off: ``dataclasses.replace(body, cutoff_d=12.5)`` (a longer reach for
    far points at a small cost in speed).

Conventions:

* World = the camera's optical frame (x right, y down, z forward), metres. Body frame
  (rest pose): x forward, y the person's left, z up, origin at the midpoint of the hip
  centres. ``T_world_pelvis = Trans(root_tx, root_ty, root_tz) @ R_UP @ Rz(root_yaw)
  @ Ry(root_pitch) @ Rx(root_roll)``, where ``R_UP`` (the fixed ``rest_rpy`` of
  ``root_yaw``) stands the body upright in the optical frame: zero angles = upright,
  facing away from the camera; ``root_yaw = pi`` faces the camera.
  ``default_body(upright_in_optical_frame=False)`` drops ``R_UP`` for z-up worlds.
* Revolute joints: one DoF each about a fixed axis of its own frame; a 2-/3-DoF joint is a
  chain of 1-DoF joints at one position (the order and axes are listed in
  :mod:`bodyfit_ros.model.default_body`).
* Shape vector: widths of all parts, then lengths, 1.0 = default. A part's width scales
  its metaballs (centres and radii) across its segment axis, its length along it, and
  both scale the offsets of the joints attached to it.
* Field: ``F = sum_i max(exp(-2 d_i) - exp(-2 cutoff_d), 0)``, inside the body ``F > T``;
  ``T = exp(-2)`` makes a lone metaball's skin (almost exactly) its ellipsoid.
"""

from bodyfit_ros.model.body import (
    BodyModel,
    Ellipsoids,
    FieldResult,
    Frames,
    KeypointDef,
    KeypointResult,
    Part,
)
from bodyfit_ros.model.bvh import to_bvh, write_bvh
from bodyfit_ros.model.default_body import default_body
from bodyfit_ros.model.io import (
    body_from_dict,
    body_to_dict,
    load_body,
    save_body,
    to_urdf,
    write_urdf,
)
from bodyfit_ros.model.layout import BodyLayout, KeypointSources
from bodyfit_ros.model.mesh import mesh_report, read_ply, skin_mesh, write_ply
from bodyfit_ros.model.skeleton import Skeleton
from bodyfit_ros.model.state import SHAPE_LOWER, SHAPE_UPPER, StateLayout

__all__ = [
    'SHAPE_LOWER', 'SHAPE_UPPER', 'BodyLayout', 'BodyModel', 'Ellipsoids', 'FieldResult',
    'Frames', 'KeypointDef', 'KeypointResult', 'KeypointSources', 'Part', 'Skeleton',
    'StateLayout', 'body_from_dict', 'body_to_dict', 'default_body', 'load_body',
    'mesh_report', 'read_ply', 'save_body', 'skin_mesh', 'to_bvh', 'to_urdf', 'write_bvh',
    'write_ply', 'write_urdf',
]
