"""Mesh generation, OBJ round trip, rim/handle detection and malformed meshes."""

import numpy as np
import pytest

from davs.sim.bag_mesh import (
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


def test_too_many_nodes(tmp_path):
    m = generate_bag(BagShape(spacing=1 / 6))
    path = tmp_path / "bag.obj"
    write_obj(m, path)
    with pytest.raises(ValueError, match="more than the limit"):
        load_bag_obj(path, max_nodes=100)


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
