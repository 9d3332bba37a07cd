"""The visual meshes of the MJCF: the solder mask is the collision board's surface, the
cameras see the meshes and not the (hidden) collision geometry."""

from __future__ import annotations

import math
import os

import mujoco
import numpy as np
import pytest

from plant import Plant, build_mjcf, no_variation
from plant.sim.mjcf import board_layout
from vsdata.cards import BUILTIN_CARDS, load_card

os.environ.setdefault("MUJOCO_GL", "egl")


def _mesh_triangles(model: mujoco.MjModel, name: str) -> np.ndarray:
    """World-frame triangles ``[n, 3, 3]`` of the mesh geom ``name`` (static body at rest)."""
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    g = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)
    m = int(model.geom_dataid[g])
    verts = model.mesh_vert[model.mesh_vertadr[m] : model.mesh_vertadr[m] + model.mesh_vertnum[m]]
    faces = model.mesh_face[model.mesh_faceadr[m] : model.mesh_faceadr[m] + model.mesh_facenum[m]]
    world = verts.astype(np.float64) @ data.geom_xmat[g].reshape(3, 3).T + data.geom_xpos[g]
    return world[faces]


@pytest.mark.parametrize("name", BUILTIN_CARDS)
def test_the_mask_covers_the_board_but_its_holes(name: str) -> None:
    card = load_card(name)
    model = mujoco.MjModel.from_xml_string(build_mjcf(card))
    tri = _mesh_triangles(model, "mask")
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    normal = np.cross(e1, e2)
    top = (np.abs(tri[..., 2]).max(axis=1) < 1e-7) & (normal[:, 2] > 0)
    # The top faces wind counter-clockwise seen from above and tile the board minus the
    # octagonal holes (inradius = the hole radius, the collision boxes' hole).
    x0, x1, y0, y1 = board_layout(card).extent
    r = card.hole.diameter / 2
    octagon = 8.0 * r * r * math.tan(math.pi / 8.0)
    expect = (x1 - x0) * (y1 - y0) - card.pins.count * octagon
    assert 0.5 * normal[top, 2].sum() == pytest.approx(expect, rel=1e-5)
    # No top face reaches into a hole: every triangle's centroid lies outside the octagons.
    centroids = tri[top].mean(axis=1)[:, :2]
    for hx, hy in card.pins.positions():
        d = centroids - np.array([hx, hy])
        inradius_dist = np.max(
            [np.abs(d @ np.array([math.cos(a), math.sin(a)])) for a in np.arange(4) * math.pi / 4],
            axis=0,
        )
        assert inradius_dist.min() > r - 1e-9


def test_the_cameras_see_the_meshes_not_the_collision_boxes() -> None:
    card = load_card("DSUB")
    plant = Plant(card, no_variation(card))
    model = plant.model
    colliding = [
        g for g in range(model.ngeom) if model.geom_contype[g] or model.geom_conaffinity[g]
    ]
    board = [g for g in colliding if model.geom_conaffinity[g]]
    assert board and all(model.geom_group[g] == 3 for g in board)  # hidden by default
    shown = plant.render(groups=(0, 1, 2))
    plain = plant.render()
    assert all(np.array_equal(a, b) for a, b in zip(shown, plain, strict=True))
    # Showing the hidden collision boxes as well changes no more than a few edge pixels:
    # the mask is the boxes' visible surface.
    boxes = plant.render(groups=(0, 1, 2, 3))
    for a, b in zip(plain, boxes, strict=True):
        differs = np.abs(a.astype(int) - b.astype(int)).max(axis=-1) > 8
        assert differs.mean() < 1e-3
