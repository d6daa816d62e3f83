"""The candidates' perception matrix: the compiled pair path equals the models' numpy value."""

import numpy as np
import pytest
import trimesh

from planner._jit import jit_enabled
from planner.geometry.surface import SurfaceQuery
from planner.perception import make_perception
from planner.planners.viewpoints.candidates import perception_matrix

pytestmark = pytest.mark.skipif(not jit_enabled(), reason="compares the compiled path with numpy")


@pytest.mark.parametrize(
    "perception", [{"model": "camera", "standoff_m": 4.0, "occlusion": True}, {"model": "ellipsoid"}]
)
def test_compiled_pairs_equal_the_numpy_value(monkeypatch, perception):
    mesh = trimesh.creation.annulus(r_min=3.0, r_max=4.0, height=12.0)
    surface = SurfaceQuery.from_mesh(mesh.vertices, mesh.faces)
    q, face = trimesh.sample.sample_surface_even(mesh, 600, seed=3)
    m = mesh.face_normals[face]
    model = make_perception(perception, surface=surface)
    rng = np.random.default_rng(2)
    pick = rng.integers(0, len(q), 150)
    p, n = model.optimal_pose(q[pick], m[pick])
    p = p + rng.normal(scale=0.8, size=p.shape)
    compiled = perception_matrix(p, n, q, m, model)
    monkeypatch.setenv("PLANNER_JIT", "0")
    reference = perception_matrix(p, n, q, m, model)
    assert reference.nnz > 1000  # the poses see many landmarks
    # Same entries (a pair at a support's edge may differ by rounding, its value ~0 there).
    np.testing.assert_allclose(compiled.toarray(), reference.toarray(), rtol=0, atol=2e-6)
    assert abs(compiled.nnz - reference.nnz) <= 0.001 * reference.nnz
    if perception.get("occlusion"):
        # The ring blocks some lines of sight: the compiled path's own ray casting is exercised.
        open_sky = make_perception({**perception, "occlusion": False})
        monkeypatch.delenv("PLANNER_JIT")
        assert perception_matrix(p, n, q, m, open_sky).nnz > compiled.nnz
