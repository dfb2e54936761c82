"""The controllers' registry: every plug-in builds a discrete diagram with the shared
ports, everything that lists controllers reads the registry, a continuous state is refused
at build time, and old scenario fields point to their new place."""

import re

import numpy as np
import pytest

from emrm_drake.arm.plant import make_plant
from emrm_drake.experiments.control_design import design_controller, make_controller
from emrm_drake.experiments.scenario import ScenarioError, load_scenario, scenario_path
from emrm_drake.systems.controllers import (Controller, ControllerError, build_checked,
                                            controller_names, controllers, register,
                                            unregister)
from emrm_drake.systems.controllers.registry import PORTS_IN, PORT_OUT

NAMES = controller_names()


def test_the_registry_holds_the_committed_controllers_in_order():
    assert NAMES[:4] == ("belbic-smc", "smc", "smc-boundary", "computed-torque")
    assert "pd" in NAMES
    labels = [c.label for c in controllers().values()]
    keys = [c.key() for c in controllers().values()]
    assert len(set(labels)) == len(labels) and len(set(keys)) == len(keys)


@pytest.mark.parametrize("name", NAMES)
def test_every_controller_builds_a_discrete_diagram_with_the_shared_ports(name):
    s = load_scenario(scenario_path("case_study"), controller=name)
    nominal = make_plant(s.spec())
    design = design_controller(s, nominal)
    again = design_controller(load_scenario(scenario_path("case_study"), controller=name,
                                            seed=7), nominal)
    assert repr(design.gains) == repr(again.gains)  # a-priori: the same for every seed
    for diagnostics in (True, False):
        diagram = make_controller(s, nominal, design, diagnostics=diagnostics)
        assert diagram.get_name() == name
        assert all(diagram.HasInputPort(p) for p in PORTS_IN)
        assert diagram.HasOutputPort(PORT_OUT)
        ctx = diagram.CreateDefaultContext()
        assert ctx.num_continuous_states() == 0
        assert diagram.GetOutputPort(PORT_OUT).size() == nominal.num_velocities()


class _DrakePid(Controller):
    """Drake's PidController with its integral: continuous state."""

    name = "drake-pid-test"
    label = "Drake PID (test)"

    def build(self, nominal_plant, gains, params, inputs, diagnostics=True):
        from pydrake.systems.controllers import PidController
        from pydrake.systems.framework import DiagramBuilder
        from pydrake.systems.primitives import PassThrough

        n = nominal_plant.num_velocities()
        builder = DiagramBuilder()
        pid = builder.AddSystem(PidController(np.ones(n), np.ones(n), np.ones(n)))
        builder.ExportInput(pid.get_input_port_estimated_state(), "estimated_state")
        builder.ExportInput(pid.get_input_port_desired_state(), "desired_state")
        unused = builder.AddSystem(PassThrough(n))
        builder.ExportInput(unused.get_input_port(), "desired_acceleration")
        builder.ExportOutput(pid.get_output_port_control(), "generalized_force")
        return builder.Build()


def test_a_controller_with_continuous_state_is_refused_when_built():
    register(_DrakePid)
    try:
        s = load_scenario(scenario_path("case_study"), controller="drake-pid-test")
        from emrm_drake.experiments.case_study import build_case_study

        with pytest.raises(ScenarioError, match="continuous state.*discrete at the control "
                                                "period") as e:
            build_case_study(s)
        assert "\n" not in str(e.value)
    finally:
        unregister("drake-pid-test")
    assert "drake-pid-test" not in controller_names()


def test_registration_errors_are_one_line():
    class Bad(Controller):
        name = "Bad Name"
        label = "x"

    with pytest.raises(ControllerError, match="lower-case"):
        register(Bad)

    class Twice(Controller):
        name = "smc"
        label = "again"

    with pytest.raises(ControllerError, match="registered twice"):
        register(Twice)

    class NoPorts(Controller):
        name = "no-ports"
        label = "no ports"

        def build(self, *args, **kwargs):
            from pydrake.systems.framework import DiagramBuilder
            from pydrake.systems.primitives import PassThrough

            b = DiagramBuilder()
            p = b.AddSystem(PassThrough(1))
            b.ExportInput(p.get_input_port(), "estimated_state")
            b.ExportOutput(p.get_output_port(), "generalized_force")
            return b.Build()

    with pytest.raises(ControllerError, match="no port desired_state, desired_acceleration"):
        build_checked(NoPorts(), None, None, None, None)


@pytest.mark.parametrize("text, needle", [
    ("control: {belbic: {mu: 2}}\n", "control.belbic has moved to control.belbic_smc"),
    ("control: {computed_torque_bandwidth: 30}\n",
     "control.computed_torque_bandwidth has moved to control.computed_torque.bandwidth"),
    ("control: {computed_torque_anti_windup: false}\n",
     "control.computed_torque_anti_windup has moved to control.computed_torque.anti_windup"),
    ("control: {pd: {bandwidth: -1}}\n", "control.pd.bandwidth must be a number in (0, 10000] rad/s"),
    ("control: {computed_torque: {bandwidth: 0}}\n",
     "control.computed_torque.bandwidth must be a number in (0, 10000] rad/s"),
    ("control: {smc: {}}\n", "unknown field 'control.smc'"),
])
def test_old_and_bad_control_fields_are_one_line(text, needle):
    with pytest.raises(ScenarioError, match=re.escape(needle)) as e:
        load_scenario(text=text)
    assert "\n" not in str(e.value)


def test_the_cli_and_the_gain_search_list_what_the_registry_holds(capsys):
    from emrm_drake.batch.tuning import DEFAULT_PARAMS
    from emrm_drake.cli import main

    assert set(DEFAULT_PARAMS) == {n for n, c in controllers().items() if c.tunable}
    assert "pd" not in DEFAULT_PARAMS and "computed-torque" not in DEFAULT_PARAMS
    assert main(["simulate", "case_study", "--controller", "nope"]) == 2
    err = capsys.readouterr().err
    assert all(f"'{n}'" in err for n in NAMES)
    assert main(["tune", "case_study", "--controller", "pd", "--out", "x"]) == 2
    assert "invalid choice: 'pd'" in capsys.readouterr().err


def test_an_old_field_on_the_command_line_names_its_new_place(capsys):
    from emrm_drake.cli import main

    assert main(["simulate", "case_study", "--set", "control.belbic.mu=2"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == ("emrm: error: --set control.belbic.mu: control.belbic has moved to "
                   "control.belbic_smc"), err


def test_a_plugin_without_a_law_is_refused_when_registered():
    class NoLaw(Controller):
        name = "no-law"
        label = "no law"

    with pytest.raises(ControllerError, match="no-law.*abstract method.*build"):
        register(NoLaw)
    assert "no-law" not in controller_names()
