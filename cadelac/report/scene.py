"""A MuJoCo model of an arm for *drawing* it: its URDF's visual meshes on its kinematic tree.

The simulator's model (:mod:`cadelac.sim.mjcf`) draws capsules; this one loads the URDF's
visual geometry through Pinocchio (the same reduced model as the nominal one, fingers locked,
so a logged ``q`` puts every link exactly where the simulator had it) and builds it with
:class:`mujoco.MjSpec`. Meshes MuJoCo reads itself (STL, OBJ, MSH) are loaded from their
files; COLLADA meshes (both arms' visual meshes) through :mod:`cadelac.report.collada`.
Nothing here has dynamics: the model is posed with ``mj_kinematics``.

The payload is a sphere at its centre of mass in the end-effector frame, whose volume
scales with the mass: radius ``r = (3 m / (4 π ρ))^(1/3)`` with ``ρ =``
:data:`PAYLOAD_DENSITY` (1 kg gives r = 6.2 cm); it is hidden while the mass is zero.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin

from cadelac.report.collada import MeshFileError, MeshPart, read_collada
from cadelac.robot.nominal import build_pinocchio_model
from cadelac.robot.spec import RobotSpec

PAYLOAD_DENSITY = 1000.0
"""Density of the drawn payload [kg/m³] (water): only its size on screen depends on it."""
PAYLOAD_GEOM = "payload_vis"
OFFSAMPLES = 0
"""Multisampling of the offscreen buffer: none, because on a software renderer (Mesa's
llvmpipe, what EGL gives a server without a GPU) 4x MSAA made a 640x480 frame about three
times slower (reading the pixels waits for the resolve); H.264 softens the edges anyway."""
MESH_CELL = 0.003
"""Grid [m] the visual meshes are simplified on (:func:`simplified`): 3 mm is under a pixel
at the default camera distance and cuts the Panda's 150 k triangles to about a third, which
a software renderer draws in proportion faster."""
_MUJOCO_MESH_SUFFIXES = (".stl", ".obj", ".msh")


def payload_radius(mass: float) -> float:
    """Radius [m] of the drawn payload of ``mass`` [kg] (0 for no payload)."""
    return float((3.0 * max(mass, 0.0) / (4.0 * np.pi * PAYLOAD_DENSITY)) ** (1.0 / 3.0))


@dataclass(frozen=True)
class RobotScene:
    """A compiled visual model and what the renderer needs to pose it."""

    model: mujoco.MjModel
    nq: int
    payload_geom: int  # geom id of the payload sphere
    payload_body: int  # body id of the end-effector frame the payload hangs from


def _quat(R: np.ndarray) -> list[float]:
    q = pin.Quaternion(R)
    return [q.w, q.x, q.y, q.z]


def _package_dirs(urdf: Path) -> list[str]:
    # ``package://example-robot-data/robots/...`` resolves against a folder that contains
    # ``example-robot-data``: the URDF's ancestors include it.
    return [str(p) for p in urdf.parents]


def simplified(part: MeshPart, cell: float) -> MeshPart:
    """``part`` with its vertices merged on a grid of ``cell`` [m] (vertex clustering):
    each occupied cell keeps the mean of its vertices, and triangles that collapse are
    dropped. Shapes keep their outline to about ``cell``; the triangle count falls a lot
    for finely tessellated CAD meshes."""
    if cell <= 0.0:
        return part
    keys = np.floor(part.vertices / cell).astype(np.int64)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    merged = np.zeros((counts.size, 3))
    np.add.at(merged, inverse, part.vertices)
    merged /= counts[:, None]
    faces = inverse[part.faces]
    keep = (
        (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
    )
    faces = faces[keep]
    # Duplicate triangles (the same three cells) add nothing; the first of each is kept.
    _, first = np.unique(np.sort(faces, axis=1), axis=0, return_index=True)
    faces = faces[np.sort(first)]
    used = np.unique(faces)
    if used.size < 4 or faces.shape[0] < 4:  # a part smaller than the grid stays as it is
        return part
    remap = np.full(counts.size, -1, dtype=np.int64)
    remap[used] = np.arange(used.size)
    return MeshPart(merged[used].astype(np.float32), remap[faces].astype(np.int32), part.rgba)


@cache
def _mesh_parts(path: str) -> tuple[MeshPart, ...]:
    return tuple(simplified(p, MESH_CELL) for p in read_collada(Path(path)))


def build_scene(spec: RobotSpec, width: int, height: int) -> RobotScene:
    """The visual model of ``spec`` with an offscreen buffer of ``width`` x ``height`` px.

    Raises:
        MeshFileError: a visual mesh that cannot be read.
    """
    model = build_pinocchio_model(spec)
    full = pin.buildModelFromUrdf(str(spec.urdf_path))
    geom = pin.buildGeomFromUrdf(
        full,
        str(spec.urdf_path),
        pin.GeometryType.VISUAL,
        package_dirs=_package_dirs(spec.urdf_path),
    )
    lock = [full.getJointId(n) for n in spec.locked_joints if full.existJointName(n)]
    if lock:
        _, reduced = pin.buildReducedModel(full, [geom], lock, pin.neutral(full))
        geom = reduced[0]

    ms = mujoco.MjSpec()
    ms.modelname = f"{spec.name}_visual"
    ms.compiler.degree = False
    ms.visual.global_.offwidth = width
    ms.visual.global_.offheight = height
    ms.visual.quality.offsamples = OFFSAMPLES
    ms.visual.headlight.ambient = [0.35, 0.35, 0.35]
    ms.visual.headlight.diffuse = [0.5, 0.5, 0.5]
    world = ms.worldbody
    ms.add_texture(
        name="sky",
        type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
        rgb1=[0.85, 0.88, 0.92],
        rgb2=[0.45, 0.5, 0.58],
        width=64,
        height=384,
    )
    world.add_light(pos=[0.5, -0.5, 2.5], dir=[-0.2, 0.2, -1.0], castshadow=False)
    floor_tex = ms.add_texture(
        name="grid",
        type=mujoco.mjtTexture.mjTEXTURE_2D,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
        rgb1=[0.32, 0.34, 0.38],
        rgb2=[0.26, 0.28, 0.32],
        width=256,
        height=256,
    )
    floor_mat = ms.add_material(name="floor", texrepeat=[8, 8], reflectance=0.0)
    floor_mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = floor_tex.name
    world.add_geom(
        type=mujoco.mjtGeom.mjGEOM_PLANE, size=[2.0, 2.0, 0.05], material="floor", contype=0
    )

    bodies: dict[int, mujoco.MjsBody] = {0: world}
    for j in range(1, model.njoints):
        M = model.jointPlacements[j]
        body = bodies[int(model.parents[j])].add_body(
            name=f"{model.names[j]}_body", pos=M.translation.tolist(), quat=_quat(M.rotation)
        )
        # Massless visual bodies: give each a token inertia so the spec compiles.
        body.mass, body.inertia, body.explicitinertial = 1e-3, [1e-6] * 3, True
        axis = {"JointModelRX": [1, 0, 0], "JointModelRY": [0, 1, 0]}.get(
            model.joints[j].shortname(), [0, 0, 1]
        )
        if model.joints[j].shortname() == "JointModelRevoluteUnaligned":
            axis = np.asarray(model.joints[j].axis, dtype=float).tolist()
        body.add_joint(name=model.names[j], type=mujoco.mjtJoint.mjJNT_HINGE, axis=axis)
        bodies[j] = body

    n_mesh = 0
    for obj in geom.geometryObjects:
        path = Path(obj.meshPath)
        body = bodies[int(obj.parentJoint)]
        pos, quat = obj.placement.translation.tolist(), _quat(obj.placement.rotation)
        scale = np.asarray(obj.meshScale, dtype=float).tolist()
        if path.suffix.lower() == ".dae":
            for part in _mesh_parts(str(path)):
                name = f"mesh{n_mesh}"
                n_mesh += 1
                ms.add_mesh(
                    name=name,
                    uservert=part.vertices.ravel().tolist(),
                    userface=part.faces.ravel().tolist(),
                    scale=scale,
                )
                body.add_geom(
                    type=mujoco.mjtGeom.mjGEOM_MESH,
                    meshname=name,
                    pos=pos,
                    quat=quat,
                    rgba=list(part.rgba),
                    contype=0,
                    conaffinity=0,
                    mass=0.0,
                )
        elif path.suffix.lower() in _MUJOCO_MESH_SUFFIXES:
            if not path.is_file():
                raise MeshFileError(f"{path}: visual mesh not found")
            name = f"mesh{n_mesh}"
            n_mesh += 1
            ms.add_mesh(name=name, file=str(path), scale=scale)
            rgba = np.asarray(obj.meshColor, dtype=float).tolist()
            body.add_geom(
                type=mujoco.mjtGeom.mjGEOM_MESH,
                meshname=name,
                pos=pos,
                quat=quat,
                rgba=rgba,
                contype=0,
                conaffinity=0,
                mass=0.0,
            )
        # Primitive visuals (boxes, cylinders) and unreadable formats are not drawn.

    ee = model.frames[model.getFrameId(spec.ee_frame)]
    ee_body = bodies[int(ee.parentJoint)].add_body(
        name="ee_frame",
        pos=ee.placement.translation.tolist(),
        quat=_quat(ee.placement.rotation),
    )
    ee_body.mass, ee_body.inertia, ee_body.explicitinertial = 1e-3, [1e-6] * 3, True
    ee_body.add_geom(
        name=PAYLOAD_GEOM,
        type=mujoco.mjtGeom.mjGEOM_SPHERE,
        size=[0.05, 0, 0],
        rgba=[0.85, 0.35, 0.15, 0.0],
        contype=0,
        conaffinity=0,
        mass=0.0,
    )
    compiled = ms.compile()
    return RobotScene(
        model=compiled,
        nq=model.nq,
        payload_geom=mujoco.mj_name2id(compiled, mujoco.mjtObj.mjOBJ_GEOM, PAYLOAD_GEOM),
        payload_body=mujoco.mj_name2id(compiled, mujoco.mjtObj.mjOBJ_BODY, "ee_frame"),
    )
