"""make_perception: the registry, parameter parsing and field-named errors."""

import subprocess
import sys

import numpy as np
import pytest

from planner.perception import MODELS, PerceptionModel, make_perception
from planner.perception.ellipsoid import Ellipsoid
from planner.scenario import ScenarioError


def test_registry_names():
    assert set(MODELS) == {"ellipsoid", "camera", "footprint6"}
    assert len(MODELS) == 3
    config_cls, model_cls = MODELS["ellipsoid"]
    assert model_cls is Ellipsoid and config_cls.__name__ == "EllipsoidConfig"


def test_builds_ellipsoid_with_parameters():
    model = make_perception({"model": "ellipsoid", "r": 1.5, "R": 4})
    assert isinstance(model, Ellipsoid) and isinstance(model, PerceptionModel)
    assert model.r == 1.5 and model.R == 4.0 and model.sensing_radius == 5.5
    p_star, n_star = model.optimal_pose(np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]))
    np.testing.assert_allclose(p_star, [[0.0, 0.0, 1.5]])


def test_default_model_and_parameters():
    assert isinstance(make_perception(None), Ellipsoid)
    assert isinstance(make_perception({}), Ellipsoid)
    assert make_perception({"R": 3.0}).R == 3.0
    with pytest.raises(ScenarioError, match="perception.model"):
        make_perception({}, default_model="no-such-model")


@pytest.mark.parametrize(
    "spec, message",
    [
        ({"model": "ellipsoid", "r": 2.0, "R": 2.0}, r"^perception\.r: must be < R"),
        ({"model": "ellipsoid", "r": 3.0, "R": 2.0}, r"^perception\.r: must be < R"),
        ({"model": "ellipsoid", "r": -1.0}, r"^perception\.r: must be > 0"),
        ({"model": "ellipsoid", "R": "big"}, r"^perception\.R: must be a number"),
        ({"model": "ellipsoid", "R": float("nan")}, r"^perception\.R: must be a finite number"),
        ({"model": "ellipsoid", "radius": 1.0}, r"^perception\.radius: unknown field"),
        ({"model": "lidar"}, r"^perception\.model: unknown model 'lidar'"),
        ({"model": 3}, r"^perception\.model: unknown model 3"),
    ],
)
def test_bad_parameters_name_the_field(spec, message):
    with pytest.raises(ScenarioError, match=message):
        make_perception(spec)


def test_spec_must_be_an_object():
    with pytest.raises(ScenarioError, match="^perception: must be an object"):
        make_perception(["ellipsoid"])


def test_spec_is_not_mutated():
    spec = {"model": "ellipsoid", "r": 1.0}
    make_perception(spec)
    assert spec == {"model": "ellipsoid", "r": 1.0}


def test_footprint6_is_imported_lazily():
    # Importing the package and building another model must not import footprint6, so a
    # missing or broken footprint6 module cannot break the other models.
    code = (
        "import sys; from planner.perception import make_perception, MODELS; "
        "make_perception({'model': 'ellipsoid'}); assert 'footprint6' in MODELS; "
        "print('planner.perception.footprint6' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_footprint6_builds_or_reports_unavailable():
    try:
        import planner.perception.footprint6  # noqa: F401
    except ImportError:
        with pytest.raises(ScenarioError, match="^perception.model: model 'footprint6' is not available"):
            make_perception({"model": "footprint6"})
    else:
        model = make_perception({"model": "footprint6"})
        assert model.name == "footprint6"
        config_cls, model_cls = MODELS["footprint6"]
        assert isinstance(model, model_cls) and config_cls.__name__ == "Footprint6Config"


def test_builds_camera_and_passes_the_surface():
    import trimesh

    from planner.geometry.surface import SurfaceQuery
    from planner.perception.camera import Camera

    box = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    surface = SurfaceQuery.from_mesh(box.vertices, box.faces)
    model = make_perception({"model": "camera", "target_gsd_mm": 1.0, "image_width_px": 6000}, surface=surface)
    assert isinstance(model, Camera) and model.surface is surface and model.occludes
    assert model.gsd_mm(model.standoff) == pytest.approx(1.0)
    # The camera's construction-time check gets the same field-named prefix.
    with pytest.raises(ScenarioError, match=r"^perception\.occlusion:"):
        make_perception({"model": "camera", "target_gsd_mm": 1.0})
    assert make_perception({"model": "camera", "occlusion": False}).occludes is False
