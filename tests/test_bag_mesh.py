"""Mesh generation, OBJ round trip, rim/handle detection and malformed meshes."""

import numpy as np
import pytest

from davs.sim.bag_mesh import (
    EXTENT_RANGE,
    BagMesh,
    BagShape,
    find_rim_and_handles,
    generate_bag,
    load_bag_obj,
    training_shape,
    unseen_shapes,
    write_obj,
)


def test_training_mesh_budget_and_structure():
    m = generate_bag()
    assert 300 <= m.num_nodes <= 500  # the speed budget of the issue
    assert len(m.rim) == 36
    rim_z = m.vertices[m.rim, 2]
    np.testing.assert_allclose(rim_z, training_shape().height)
    # handles sit above the rim, left on -y, right on +y
    assert np.all(m.vertices[m.left_handle, 2] > rim_z.max())
    assert np.all(m.vertices[m.left_handle, 1] < 0) and np.all(m.vertices[m.right_handle, 1] > 0)
    # every face references valid, distinct vertices
    assert m.faces.max() < m.num_nodes
    assert np.all((m.faces[:, 0] != m.faces[:, 1]) & (m.faces[:, 1] != m.faces[:, 2]))


@pytest.mark.parametrize("shape", [training_shape(), *unseen_shapes()[::7]])
def test_rim_detection_on_generated_meshes(tmp_path, shape):
    m = generate_bag(shape)
    path = tmp_path / "bag.obj"
    write_obj(m, path)
    loaded = load_bag_obj(path)
    np.testing.assert_allclose(loaded.vertices, m.vertices, atol=1e-6)
    rim = set(loaded.rim.tolist())
    # The detected rim is the opening loop minus the handle flaps: a subset of the true rim
    # (the rim under each handle belongs to the handle's hole) covering most of it.
    assert rim <= set(m.rim.tolist())
    assert len(rim) >= 0.6 * len(m.rim)
    assert set(loaded.left_handle.tolist()) <= set(m.left_handle.tolist())
    assert set(loaded.right_handle.tolist()) <= set(m.right_handle.tolist())
    assert len(loaded.left_handle) >= 1 and len(loaded.right_handle) >= 1


def test_unseen_shapes_differ_from_training():
    shapes = unseen_shapes()
    assert len(shapes) >= 36
    assert training_shape() not in shapes
    assert len(set(shapes)) == len(shapes)
    for s in shapes:
        assert (s.height, s.depth) != (training_shape().height, training_shape().depth)


def _write(tmp_path, text, name="bad.obj"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_malformed_objs(tmp_path):
    with pytest.raises(ValueError, match="unreadable"):
        load_bag_obj(tmp_path / "missing.obj")
    with pytest.raises(ValueError, match="malformed"):
        load_bag_obj(_write(tmp_path, "v 0 0 zero\nf 1 2 3\n"))
    with pytest.raises(ValueError, match="no faces"):
        load_bag_obj(_write(tmp_path, "v 0 0 0\nv 1 0 0\nv 0 1 0\n"))
    with pytest.raises(ValueError, match="out of range"):
        load_bag_obj(_write(tmp_path, "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 7\n"))
    # a closed tetrahedron has no opening
    tet = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 2 3 4\nf 3 1 4\n"
    with pytest.raises(ValueError, match="no boundary loop"):
        load_bag_obj(_write(tmp_path, tet))
    binary = tmp_path / "bin.obj"
    binary.write_bytes(b"\xff\xfe\x00\x81" * 10)
    with pytest.raises(ValueError, match="unreadable"):
        load_bag_obj(binary)


def _scaled_tote(tmp_path, factor: float):
    m = generate_bag(training_shape())
    path = tmp_path / f"tote_x{factor:g}.obj"
    write_obj(BagMesh(m.vertices * factor, m.faces, m.rim, m.left_handle, m.right_handle),
              path)
    return path


@pytest.mark.parametrize("factor,extent", [(1e10, "2e+10"), (1e6, "2e+06"), (100, "200"),
                                           (0.001, "0.002")])
def test_a_tote_far_from_the_scenes_scale_is_refused_at_load(tmp_path, factor, extent):
    # x1e10 passed every check and then killed the process in PyBullet's loadSoftBody.
    path = _scaled_tote(tmp_path, factor)
    with pytest.raises(ValueError) as info:
        load_bag_obj(path)
    assert str(info.value) == (f"bag mesh {str(path)!r}: extent {extent} units (the largest "
                               f"side of its bounding box) is outside [0.2, 20]; the totes "
                               f"are about 2 units wide: scale it")


def test_the_scale_range_keeps_the_totes_that_work(tmp_path):
    # scaled copies of the 2-unit training tote reset and step from 0.8 to 12 units (v3)
    assert EXTENT_RANGE == (0.2, 20.0)
    for factor in (0.4, 1.0, 6.0):
        m = load_bag_obj(_scaled_tote(tmp_path, factor))
        assert np.max(np.ptp(m.vertices, axis=0)) == pytest.approx(2.0 * factor)


def test_a_huge_tote_fails_at_make_before_any_scene(tmp_path):
    import gymnasium as gym

    import davs  # noqa: F401 - registers the envs

    with pytest.raises(ValueError, match=r"extent 2e\+10 units .* outside \[0.2, 20\]"):
        gym.make("CubeBagClean-v3", bag_mesh=str(_scaled_tote(tmp_path, 1e10)))


def test_too_many_nodes(tmp_path):
    # Above the limit a mesh is simplified (tests/test_any_tote.py); one whose border alone
    # is over the limit is refused.
    m = generate_bag(BagShape(spacing=1 / 6))
    path = tmp_path / "bag.obj"
    write_obj(m, path)
    with pytest.raises(ValueError, match="more than the limit of 50.*boundary loops alone"):
        load_bag_obj(path, max_nodes=50)
    assert load_bag_obj(path, max_nodes=300).num_nodes <= 300


def test_open_box_without_handles_is_refused(tmp_path):
    # an open box: a rim, but nothing above it
    m = generate_bag()
    keep = np.flatnonzero(m.vertices[:, 2] <= training_shape().height + 1e-9)
    remap = -np.ones(m.num_nodes, dtype=int)
    remap[keep] = np.arange(len(keep))
    faces = remap[m.faces]
    faces = faces[np.all(faces >= 0, axis=1)]
    with pytest.raises(ValueError, match="no handle"):
        find_rim_and_handles(m.vertices[keep], faces)


def test_bad_shape_parameters():
    with pytest.raises(ValueError, match="width"):
        BagShape(width=-1.0)
    with pytest.raises(ValueError, match="opening"):
        BagShape(opening=1.5)


def shape_rise():
    return BagShape().flap_rise


def test_flap_mesh_covers_the_mouth_and_carries_the_right_handle():
    plain = generate_bag(BagShape())
    m = generate_bag(BagShape(flap=0.7))
    assert m.num_nodes <= 500  # the speed budget
    # The flap adds vertices but keeps the tote itself (bottom and walls, whose top row is
    # the rim) and the pinned handle's shape.
    n_tote = int(plain.rim.max()) + 1
    np.testing.assert_array_equal(m.rim, plain.rim)
    np.testing.assert_array_equal(m.vertices[:n_tote], plain.vertices[:n_tote])
    np.testing.assert_allclose(m.vertices[m.left_handle], plain.vertices[plain.left_handle])
    rim = m.vertices[m.rim]
    left_rim_y, right_rim_y = rim[:, 1].min(), rim[:, 1].max()
    # The EE's handle stands on the flap's free edge, beyond the far (left) wall, above the
    # rim; the pinned handle stays on the left wall.
    right = m.vertices[m.right_handle]
    assert np.all(right[:, 1] < left_rim_y - 0.05)
    assert np.all(right[:, 2] > rim[:, 2].max())
    assert np.allclose(m.vertices[m.left_handle, 1], left_rim_y)
    # Flap vertices lie over the mouth: between the right wall and beyond the left one,
    # rising slightly from the hinge.
    handle_rows = m.vertices[:, 2] > rim[:, 2].max() + shape_rise() + 1e-9
    flap = np.flatnonzero((np.arange(m.num_nodes) >= n_tote) & ~handle_rows)
    assert len(flap) > 0
    fv = m.vertices[flap]
    assert fv[:, 1].max() < right_rim_y and fv[:, 1].min() < left_rim_y
    # The flap's own faces point up (outside is +z); the handle strip is vertical.
    v = m.vertices
    n = np.cross(v[m.faces[:, 1]] - v[m.faces[:, 0]], v[m.faces[:, 2]] - v[m.faces[:, 0]])
    flap_set = set(flap.tolist())
    panel = flap_set | set(m.rim.tolist())
    on_flap = np.array([all(int(i) in panel for i in f) and any(int(i) in flap_set for i in f)
                        for f in m.faces])
    assert on_flap.sum() > 0 and np.all(n[on_flap, 2] > 0)
    with pytest.raises(ValueError, match="flap"):
        BagShape(flap=-0.1)


def test_released_totes_are_unchanged_by_the_lid_options():
    """The lid options default off: the flap and plain totes keep their exact arrays (the
    sha256 of vertices and faces, recorded at f3329ad)."""
    import hashlib

    def digest(m):
        return hashlib.sha256(m.vertices.tobytes() + m.faces.tobytes()
                              + m.rim.tobytes() + m.left_handle.tobytes()
                              + m.right_handle.tobytes()).hexdigest()[:16]

    assert digest(generate_bag(BagShape(flap=0.7))) == FLAP_TOTE_DIGEST
    assert digest(generate_bag(BagShape())) == PLAIN_TOTE_DIGEST


FLAP_TOTE_DIGEST = "a77f2ab4a01a577c"
PLAIN_TOTE_DIGEST = "4908958c0b969b1c"


def test_lid_mesh_covers_both_lips():
    from davs.sim.bag_mesh import check_cloth_mesh

    shape = BagShape(lid=True)
    m = generate_bag(shape)
    plain = generate_bag(BagShape())
    check_cloth_mesh(m.vertices, m.faces)  # a mesh the cloth simulation can use
    assert m.num_nodes <= 500
    np.testing.assert_array_equal(m.rim, plain.rim)
    rim = m.vertices[m.rim]
    left_y, right_y, top = rim[:, 1].min(), rim[:, 1].max(), rim[:, 2].max()
    # The lid's rows (hinge row first) follow the tote's walls, before the handle's arches.
    n_tote, n_row = int(m.rim.max()) + 1, int(np.sum(np.isclose(rim[:, 1], left_y)))
    n_rows = 1 + max(2, round((right_y + shape.lid_overhang - left_y) / shape.spacing))
    lv = m.vertices[n_tote:n_tote + n_row * n_rows]
    # The hinge row stands lid_hinge_height above the left lip; the lid reaches
    # lid_overhang beyond the right lip, lid_front_height above it, and is wider than the rim.
    assert np.isclose(lv[:n_row, 2], top + shape.lid_hinge_height).all()
    assert np.allclose(lv[:n_row, 1], left_y)
    body = lv[np.abs(lv[:, 1] - left_y) > 1e-9]
    assert np.isclose(body[:, 1].max(), right_y + shape.lid_overhang)
    front = lv[np.isclose(lv[:, 1], right_y + shape.lid_overhang)]
    assert np.isclose(front[:, 2].min(), top + shape.lid_front_height)
    assert np.ptp(front[:, 0]) > np.ptp(rim[:, 0]) * (1 + shape.lid_flare) - 1e-9
    # The front lip's middle is clamped; the EE's handle stands on the lid's free edge, in
    # front of the right lip.
    held = m.vertices[m.left_handle]
    assert np.allclose(held[:, 1], right_y) and np.all(np.abs(held[:, 0]) <= 0.34)
    assert set(m.left_handle.tolist()) <= set(m.rim.tolist()) and len(m.left_handle) >= 3
    assert np.allclose(m.vertices[m.right_handle, 1], right_y + shape.lid_overhang)
    assert np.all(m.vertices[m.right_handle, 2] > top + shape.lid_front_height)


def test_bad_lid_parameters():
    with pytest.raises(ValueError, match="flap or a lid"):
        BagShape(lid=True, flap=0.7)
    with pytest.raises(ValueError, match="lid_overhang"):
        BagShape(lid=True, lid_overhang=-0.1)
    with pytest.raises(ValueError, match="lid_front_height"):
        BagShape(lid=True, lid_front_height=5.0)
