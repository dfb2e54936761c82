"""Obstacle shapes: every registered shape against finite differences and Drake's own
signed distance, through the scenario loader and the plots; each shape's own analytic
test below."""

import dataclasses

import numpy as np
import pytest
from pydrake.systems.framework import DiagramBuilder

from emrm_drake.experiments.scenario import ScenarioError, load_scenario
from emrm_drake.systems.obstacles import SHAPES, add_obstacles_to_plant

CENTRE = [0.01, 0.02, 0.4]
ROTATED = [0.3, -0.2, 0.5]


def _example(shape, rng, rpy=ROTATED):
    return dataclasses.replace(SHAPES[shape].random("o", rng), position=list(CENTRE),
                               rpy=list(rpy))


def _inside(ob, rng, n):
    """n points inside `ob`, drawn in its bounding ball's cube and kept by its distance."""
    r = ob.bounding_radius()
    cand = np.asarray(ob.position) + rng.uniform(-r, r, (20000, 3))
    inside = cand[ob.distance(cand)[0] < 0]
    assert len(inside) >= n
    return inside[:n]


def _obstacle_yaml(fields: dict) -> str:
    import yaml

    return "name: x\nobstacles:\n  - " + yaml.safe_dump(fields, default_flow_style=True,
                                                         width=1000).strip() + "\n"


@pytest.mark.parametrize("shape", SHAPES)
def test_obstacle_distance_gradient(shape, rng):
    ob = _example(shape, rng)
    ob.validate()
    pts = ob.position + rng.normal(scale=0.02, size=(50, 3))
    d, g = ob.distance(pts)
    h = 1e-7
    for k in range(len(pts)):
        fd = np.array([(ob.distance(pts[k] + h * e)[0] - ob.distance(pts[k] - h * e)[0]) / (2 * h)
                       for e in np.eye(3)])
        if abs(d[k]) > 1e-4:  # away from the medial axis / edges
            np.testing.assert_allclose(g[k], fd, atol=2e-4)
    np.testing.assert_allclose(np.linalg.norm(g, axis=1), 1.0)


@pytest.mark.parametrize("rpy", [[0.0, 0.0, 0.0], ROTATED])
@pytest.mark.parametrize("shape", SHAPES)
def test_obstacle_distance_matches_scene_graph(shape, rpy, rng):
    """The planner's distances against Drake's own signed distance to a point, axis-aligned
    (where the rotation is skipped) and rotated, inside and outside."""
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph

    ob = _example(shape, rng, rpy)
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    add_obstacles_to_plant(plant, [ob])
    plant.Finalize()
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    query = scene_graph.get_query_output_port().Eval(scene_graph.GetMyContextFromRoot(context))
    pts = np.vstack([ob.position + rng.normal(scale=ob.bounding_radius(), size=(60, 3)),
                     _inside(ob, rng, 20)])
    d, g = ob.distance(pts)
    assert (d < 0).sum() >= 20
    checked = 0
    for k, p in enumerate(pts):
        (ref,) = query.ComputeSignedDistanceToPoint(p, threshold=1.0)
        assert d[k] == pytest.approx(ref.distance, abs=1e-12)
        if abs(ref.distance) > 1e-4 and np.linalg.norm(ref.grad_W) > 0.5:  # off the surface
            np.testing.assert_allclose(g[k], ref.grad_W.ravel(), atol=1e-9)
            checked += 1
    assert checked > 60


@pytest.mark.parametrize("shape", SHAPES)
def test_the_yaml_form_loads_back_as_the_same_obstacle(shape, rng):
    ob = dataclasses.replace(_example(shape, rng), position=[0.1, 0.1, 0.3])
    (loaded,) = load_scenario(text=_obstacle_yaml(ob.as_dict())).obstacles
    assert type(loaded) is type(ob) and loaded.shape == shape
    assert loaded.as_dict() == ob.as_dict()
    assert list(ob.as_dict())[:3] == ["name", "shape", "position"]


@pytest.mark.parametrize("shape", SHAPES)
def test_each_field_of_a_shape_is_checked_by_name(shape, rng):
    fields = dataclasses.replace(_example(shape, rng), position=[0.1, 0.1, 0.3]).as_dict()
    for key in fields:
        if key in ("name", "shape"):
            continue
        with pytest.raises(ScenarioError) as e:
            load_scenario(text=_obstacle_yaml({**fields, key: -1}))
        assert str(e.value).startswith(f"obstacles.o.{key}") and "\n" not in str(e.value)


@pytest.mark.parametrize("shape", SHAPES)
def test_another_shapes_field_and_an_unknown_shape_are_refused(shape, rng):
    fields = dataclasses.replace(_example(shape, rng), position=[0.1, 0.1, 0.3]).as_dict()
    mine = {f.name for f in dataclasses.fields(SHAPES[shape])}
    for other in SHAPES.values():
        for f in dataclasses.fields(other):
            if f.name not in mine:
                with pytest.raises(ScenarioError) as e:
                    load_scenario(text=_obstacle_yaml({**fields, f.name: 0.01}))
                assert str(e.value).startswith(f"unknown field 'obstacles.o.{f.name}'")
                assert "\n" not in str(e.value)
    with pytest.raises(ScenarioError) as e:
        load_scenario(text=_obstacle_yaml({**fields, "shape": "cone"}))
    assert str(e.value) == (f"obstacles.o.shape must be one of {', '.join(SHAPES)} "
                            f"(got 'cone')")


@pytest.mark.parametrize("shape", SHAPES)
def test_the_path_figure_draws_every_shape(shape, rng, tmp_path):
    from types import SimpleNamespace

    from emrm_drake.experiments.case_study_plots import _path_figure, obstacle_surface
    from emrm_drake.runtime.files import save_figure

    ob = _example(shape, rng)
    P = obstacle_surface(ob)
    assert P.shape[-1] == 3 and np.all(np.isfinite(P))
    np.testing.assert_allclose(ob.distance(P.reshape(-1, 3) * 1e-3)[0], 0.0, atol=1e-12)
    path = np.linspace(CENTRE, np.add(CENTRE, 0.05), 20) * 1e3
    fig = _path_figure(SimpleNamespace(obstacles=[ob]), path, path, path[-1])
    assert save_figure(fig, tmp_path / "path.png").stat().st_size > 0


@pytest.mark.parametrize("shape", SHAPES)
def test_the_bounding_radius_holds_the_surface(shape, rng):
    ob = _example(shape, rng)
    reach = np.linalg.norm(ob.surface().reshape(-1, 3) - ob.position, axis=1)
    assert reach.max() <= ob.bounding_radius() * (1 + 1e-12)


def test_an_obstacle_without_a_shape_is_a_sphere():
    (ob,) = load_scenario(text=_obstacle_yaml({"name": "o", "radius": 0.01,
                                               "position": [0.1, 0.1, 0.3]})).obstacles
    assert ob.shape == "sphere" and ob.radius == 0.01


def test_capsule_distance_is_the_distance_to_its_segment_less_its_radius(rng):
    """Against the textbook formula in the world frame: the segment's ends from the pose,
    the nearest point by projection, clamped; rotated, inside and outside."""
    from pydrake.math import RollPitchYaw

    from emrm_drake.systems.obstacles import CapsuleObstacle

    for _ in range(5):
        ob = CapsuleObstacle(name="c", radius=rng.uniform(0.003, 0.01),
                             length=rng.uniform(0.005, 0.05), position=rng.normal(size=3).tolist(),
                             rpy=rng.uniform(-np.pi, np.pi, 3).tolist())
        ob.validate()
        axis = RollPitchYaw(ob.rpy).ToRotationMatrix().matrix()[:, 2]
        a = np.asarray(ob.position) - 0.5 * ob.length * axis
        b = a + ob.length * axis
        pts = np.vstack([ob.position + rng.normal(scale=0.03, size=(300, 3)),
                         _inside(ob, rng, 50)])
        t = np.clip((pts - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)
        off = pts - (a + t[:, None] * (b - a))
        n = np.linalg.norm(off, axis=1)
        d, g = ob.distance(pts)
        assert (d < 0).sum() >= 50 and (d > 0).sum() >= 100
        np.testing.assert_allclose(d, n - ob.radius, rtol=0, atol=1e-15)
        np.testing.assert_allclose(g, off / n[:, None], rtol=0, atol=1e-12)
    centre = np.asarray(ob.position)  # on the segment: a unit gradient all the same
    assert ob.distance(centre)[0] == pytest.approx(-ob.radius)
    assert np.linalg.norm(ob.distance(centre)[1]) == pytest.approx(1.0)


def test_a_capsule_scenario_simulates_with_plots_and_replay(tmp_path):
    from emrm_drake.cli import main
    from emrm_drake.experiments.scenario import scenario_path
    from emrm_drake.runtime.replay import embedded_commands

    text = scenario_path("case_study").read_text().replace(
        "{name: rock1, shape: sphere, radius: 0.008, position: [0.016, 0.020, 0.426]}",
        "{name: pill, shape: capsule, radius: 0.006, length: 0.02, position: [0.016, 0.020, "
        "0.426], rpy: [1.5708, 0.0, 0.3]}")
    assert "capsule" in text
    (tmp_path / "capsule.yaml").write_text(text)
    out = tmp_path / "run"
    assert main(["simulate", str(tmp_path / "capsule.yaml"), "--duration", "0.3",
                 "--out", str(out)]) == 0
    for name in ("path.png", "errors.png", "joint_errors.png", "replay.html", "metrics.json"):
        assert (out / name).stat().st_size > 0, name
    commands = b"".join(embedded_commands((out / "replay.html").read_text()))
    assert b"obstacle_pill" in commands
