"""The PD + gravity plug-in: its compiled law against numpy on random states, its gain
design, and its steady error under a constant load (the analytic d / kp)."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from emrm_drake.arm.plant import make_plant
from emrm_drake.arm.spec import ArmSpec
from emrm_drake.systems.controllers import (DesignInputs, build_checked,
                                            effort_limits_in_velocity_order, get_controller)
from emrm_drake.systems.controllers.pd import PdParams

H = 1e-3
PD = get_controller("pd")


def inputs(plant, period=H):
    n = plant.num_velocities()
    c = plant.CreateDefaultContext()
    m = np.diag(plant.CalcMassMatrix(c)).copy()
    zero = np.zeros(n)
    return DesignInputs(period, 10.0, zero, zero, m, zero + 1.0, zero + 0.1)


def test_gains_are_a_per_joint_bandwidth_on_the_nominal_inertia():
    plant = make_plant(ArmSpec(modules=1, end_effector=None))
    i = inputs(plant)
    kp, kd = PD.design(i, PdParams(bandwidth=20.0, damping_ratio=0.7))
    np.testing.assert_allclose(kp, i.start_inertia * 400.0)
    np.testing.assert_allclose(kd, 2 * 0.7 * 20.0 * i.start_inertia)
    # the sampling cap 0.1 / h wins over a larger bandwidth
    kp, _ = PD.design(inputs(plant, 1e-2), PdParams(bandwidth=50.0))
    np.testing.assert_allclose(kp, i.start_inertia * 100.0)
    with pytest.raises(ValueError, match="control.pd.bandwidth"):
        PdParams(bandwidth=0.0).validate("control.pd")


def test_compiled_law_is_pd_plus_gravity_on_random_states():
    plant = make_plant(ArmSpec())
    rng = np.random.default_rng(2)
    gains = PD.design(inputs(plant), PdParams())
    ctrl = build_checked(PD, plant, gains, PdParams(), inputs(plant))
    limit = effort_limits_in_velocity_order(plant)
    lo, hi = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    c = plant.CreateDefaultContext()
    sim = Simulator(ctrl)
    ctx = sim.get_mutable_context()
    for k in range(10):
        q, q_d = rng.uniform(lo, hi, (2, 7))
        q_d = q + (q_d - q) * (0.01 if k % 2 else 1.0)  # saturated and not
        v, v_d, a_d = rng.normal(size=(3, 7))
        for name, value in (("estimated_state", np.r_[q, v]), ("desired_state", np.r_[q_d, v_d]),
                            ("desired_acceleration", a_d)):
            ctrl.GetInputPort(name).FixValue(ctx, value)
        sim.AdvanceTo((k + 0.5) * H)
        plant.SetPositions(c, q)
        g0 = -plant.CalcGravityGeneralizedForces(c)
        np.testing.assert_allclose(ctrl.GetOutputPort("generalized_force").Eval(ctx),
                                   PD.law(q_d - q, v_d - v, g0, gains, limit),
                                   rtol=1e-12, atol=1e-12)


def test_a_constant_load_leaves_the_analytic_steady_error():
    """The exact (nominal) arm held at q_d under a constant generalized force d: at rest
    kp e = -d (gravity is compensated exactly and PD has no integral), so e = -d / kp."""
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource

    from emrm_drake.arm.plant import add_plant_and_scene_graph

    spec = ArmSpec(modules=1, end_effector=None)
    nominal = make_plant(spec)
    gains = PD.design(inputs(nominal), PdParams())
    builder = DiagramBuilder()
    plant, _, _ = add_plant_and_scene_graph(builder, spec, H)
    plant.Finalize()
    ctrl = builder.AddSystem(build_checked(PD, nominal, gains, PdParams(), inputs(nominal)))
    q_d = np.array([0.015, 0.4, 0.3])
    d = np.array([2.0, 0.05, -0.1])  # N, N m, N m: inside the effort limits with gravity
    for port, value in (("desired_state", np.r_[q_d, np.zeros(3)]),
                        ("desired_acceleration", np.zeros(3))):
        src = builder.AddSystem(ConstantVectorSource(value))
        builder.Connect(src.get_output_port(), ctrl.GetInputPort(port))
    load = builder.AddSystem(ConstantVectorSource(d))
    builder.Connect(load.get_output_port(), plant.get_applied_generalized_force_input_port())
    builder.Connect(plant.get_state_output_port(), ctrl.GetInputPort("estimated_state"))
    builder.Connect(ctrl.GetOutputPort("generalized_force"), plant.get_actuation_input_port())
    diagram = builder.Build()
    sim = Simulator(diagram)
    plant.SetPositions(plant.GetMyMutableContextFromRoot(sim.get_mutable_context()), q_d)
    sim.AdvanceTo(3.0)
    x = plant.get_state_output_port().Eval(plant.GetMyContextFromRoot(sim.get_context()))
    np.testing.assert_allclose(q_d - x[:3], -d / gains[0], rtol=1e-3, atol=1e-9)
    assert np.all(np.abs(x[3:]) < 1e-6)
