"""Issue 11, any tote: meshes above the node budget are simplified (rim and handles kept),
and a mesh the cloth cannot use is a ValueError naming the reason, never a physics
RuntimeError."""

import logging

import gymnasium as gym
import numpy as np
import pytest

import davs  # noqa: F401 - registers the envs
from davs.sim.bag_mesh import (
    MAX_NODES,
    BagMesh,
    BagShape,
    _read_obj,  # the loader's own reader, for exact positions
    check_cloth_mesh,
    find_rim_and_handles,
    generate_bag,
    load_bag_obj,
    normalize_pose,
    write_obj,
)

#: a generated tote about 6.5 x the training tote's node count
FINE = BagShape(spacing=1 / 16)


def _boundary_vertices(faces: np.ndarray) -> np.ndarray:
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    edges, counts = np.unique(e, axis=0, return_counts=True)
    return np.unique(edges[counts == 1])


def _loop_length(v: np.ndarray, loop: np.ndarray) -> float:
    q = v[loop]
    return float(np.sum(np.linalg.norm(q - np.roll(q, -1, axis=0), axis=1)))


def _positions(v: np.ndarray) -> set:
    return {tuple(np.round(x, 6)) for x in v}


@pytest.fixture(scope="module")
def fine_tote(tmp_path_factory):
    m = generate_bag(FINE)
    path = tmp_path_factory.mktemp("fine") / "fine_tote.obj"
    write_obj(m, path)
    return m, path


def test_fine_tote_is_simplified_to_the_budget_keeping_rim_and_handles(fine_tote, caplog):
    m, path = fine_tote
    assert m.num_nodes > 2000
    # what the loader sees before simplification: the OBJ in the bag frame
    v0 = normalize_pose(_read_obj(path)[0])
    rim0, left0, right0 = find_rim_and_handles(v0, m.faces)
    with caplog.at_level(logging.INFO, logger="davs.sim.bag_mesh"):
        b = load_bag_obj(path)
    # simplified to the budget, not far below it
    assert 0.9 * MAX_NODES <= b.num_nodes <= MAX_NODES
    assert b.meta["simplified_from_nodes"] == m.num_nodes
    check_cloth_mesh(b.vertices, b.faces)  # the result is a valid cloth
    # Every boundary vertex is kept at its exact position, and nothing new is on the border.
    assert _positions(b.vertices[_boundary_vertices(b.faces)]) == _positions(
        v0[_boundary_vertices(m.faces)])
    # The rim: its boundary part is original boundary, its length that of the original rim.
    boundary0 = _positions(v0[_boundary_vertices(m.faces)])
    on_border = [tuple(np.round(x, 6)) in boundary0 for x in b.vertices[b.rim]]
    assert sum(on_border) >= 0.8 * len(b.rim)
    assert _loop_length(b.vertices, b.rim) == pytest.approx(_loop_length(v0, rim0), rel=0.02)
    # The handles: the same anchor points as on the original mesh.
    assert _positions(b.vertices[b.left_handle]) == _positions(v0[left0])
    assert _positions(b.vertices[b.right_handle]) == _positions(v0[right0])
    assert np.all(b.vertices[b.left_handle, 1] < 0) and np.all(b.vertices[b.right_handle, 1] > 0)
    # one INFO line with the node counts before and after
    lines = [r.getMessage() for r in caplog.records
             if r.levelno == logging.INFO and "simplified" in r.getMessage()]
    assert len(lines) == 1
    assert f"from {m.num_nodes} to {b.num_nodes} nodes" in lines[0] and str(path) in lines[0]


def test_mesh_within_budget_is_used_as_it_is(tmp_path, caplog):
    m = generate_bag()
    path = tmp_path / "tote.obj"
    write_obj(m, path)
    with caplog.at_level(logging.INFO, logger="davs.sim.bag_mesh"):
        b = load_bag_obj(path)
    assert b.num_nodes == m.num_nodes and np.array_equal(b.faces, m.faces)
    assert "simplified_from_nodes" not in b.meta
    assert not [r for r in caplog.records if "simplified" in r.getMessage()]


def test_env_on_a_simplified_tote_resets_and_steps(fine_tote):
    _, path = fine_tote
    env = gym.make("CubeBagClean-v1", bag_mesh=str(path)).unwrapped
    try:
        assert env._external_mesh.num_nodes <= MAX_NODES
        obs, info = env.reset(seed=0)
        assert len(info["soi_world"]) == len(env._external_mesh.rim)
        for k in range(4):
            obs, _, _, trunc, info = env.step(np.array([1, 0, -0.4, 0.5, 0], dtype=np.float32))
            assert info["sim_failure"] is None, (k, info["sim_failure"])
            assert all(np.all(np.isfinite(x)) for x in obs.values())
            assert np.all(np.isfinite(info["soi_world"]))
        assert env._scene.bag_nodes_world().shape == (env._external_mesh.num_nodes, 3)
    finally:
        env.close()


def _tote_arrays():
    m = generate_bag()
    return m, m.vertices.copy(), m.faces.copy()


def _defect(kind: str) -> tuple[np.ndarray, np.ndarray]:
    m, v, f = _tote_arrays()
    a, b, c = (int(x) for x in f[len(f) // 2])  # a wall triangle
    n = len(v)
    if kind == "zero-length edge":
        # a copy of a joined to a and b by a sliver: the DEDO-backpack failure on main
        return np.vstack([v, v[a]]), np.vstack([f, [a, n, b]])
    if kind == "seam":
        # vertex a split in two: the faces after the first that use it take the copy
        uses = np.flatnonzero(np.any(f == a, axis=1))[1:]
        f2 = f.copy()
        f2[uses] = np.where(f2[uses] == a, n, f2[uses])
        return np.vstack([v, v[a]]), f2
    if kind == "zero-area":
        mid = 0.5 * (v[a] + v[b])
        return np.vstack([v, mid]), np.vstack([f, [a, n, b]])
    if kind == "vertex twice":
        return v, np.vstack([f, [a, a, b]])
    if kind == "non-manifold":
        off = v[a] + [0.0, 0.0, 0.3]
        return np.vstack([v, off]), np.vstack([f, [a, b, n]])
    if kind == "unused":
        return np.vstack([v, [0.0, 0.0, 5.0]]), f
    raise AssertionError(kind)


@pytest.mark.parametrize("kind, reason", [
    ("zero-length edge", r"duplicate \(coincident\) vertices.*zero-length edge"),
    ("seam", r"duplicate \(coincident\) vertices.*seam"),
    ("zero-area", r"1 zero-area triangles"),
    ("vertex twice", r"use a vertex twice"),
    ("non-manifold", r"shared by more than two triangles"),
    ("unused", r"1 vertices used by no triangle"),
])
def test_defective_mesh_is_refused_naming_the_reason(tmp_path, kind, reason):
    v, f = _defect(kind)
    path = tmp_path / f"{kind.replace(' ', '_')}.obj"
    write_obj(BagMesh(v, f, np.arange(3), np.arange(1), np.arange(1)), path)
    with pytest.raises(ValueError, match=reason) as err:
        load_bag_obj(path)
    assert str(path) in str(err.value)


def test_closed_mesh_is_refused(tmp_path):
    path = tmp_path / "tet.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 2 3 4\nf 3 1 4\n")
    with pytest.raises(ValueError, match="no boundary loop"):
        load_bag_obj(path)


def test_budget_the_border_cannot_meet_is_refused(tmp_path):
    m = generate_bag()  # 335 nodes, 64 of them on the border
    path = tmp_path / "tote.obj"
    write_obj(m, path)
    with pytest.raises(ValueError, match="boundary loops alone have 64 vertices"):
        load_bag_obj(path, max_nodes=60)
    # reachable in nodes, but the collapse leaves a defect: caught by the same checks
    with pytest.raises(ValueError, match="after simplification: "):
        load_bag_obj(path, max_nodes=100)
    with pytest.raises(ValueError, match="max_nodes"):
        load_bag_obj(path, max_nodes=0)


def test_mesh_that_raised_runtime_error_now_raises_value_error(tmp_path):
    # On main this mesh built, and reset() ended in "RuntimeError: could not build a valid
    # scene: cloth edge stretch inf exceeds 3.00" (the DEDO backpack's failure).
    v, f = _defect("zero-length edge")
    path = tmp_path / "sliver.obj"
    write_obj(BagMesh(v, f, np.arange(3), np.arange(1), np.arange(1)), path)
    with pytest.raises(ValueError, match="zero-length edge") as err:
        gym.make("CubeBagClean-v1", bag_mesh=str(path))
    assert str(path) in str(err.value)


@pytest.mark.slow  # the default run's time budget: see README.md, Set-up
def test_scene_build_failure_on_external_mesh_is_value_error(tmp_path, monkeypatch):
    from davs.sim.scene import BagScene, SimFailure

    def fail(self, nodes_world, max_stretch, bag_box_margin):
        raise SimFailure(f"cloth edge stretch inf exceeds {max_stretch:.2f}")

    m = generate_bag()
    path = tmp_path / "tote.obj"
    write_obj(m, path)
    monkeypatch.setattr(BagScene, "check", fail)
    env = gym.make("CubeBagClean-v1", bag_mesh=str(path))
    with pytest.raises(ValueError, match="cannot be simulated.*edge stretch inf") as err:
        env.reset(seed=0)
    assert str(path) in str(err.value) and not isinstance(err.value, RuntimeError)
    env.close()
    # the generated tote keeps its RuntimeError: there the mesh is not the user's input
    env = gym.make("CubeBagClean-v1")
    with pytest.raises(RuntimeError, match="could not build a valid scene"):
        env.reset(seed=0)
    env.close()
