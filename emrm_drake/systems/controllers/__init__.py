"""Joint-space tracking controllers as plug-ins: one module per controller, each a
`Controller` registered with `@register` (its name, label, parameter block, gain design
and law, once), found when this package is imported (`registry`). `blocks` holds what
they share. How to add one: docs/architecture.md, "Where to add"."""

from emrm_drake.systems.controllers.blocks import (  # noqa: F401
    DEFAULT_CONTROL_PERIOD, NUMPY, SwitchingGains, effort_limits_in_velocity_order,
    equivalent_control, lyapunov_gain_bound, nominal_terms, saturate, sliding_surface,
    switching_term)
from emrm_drake.systems.controllers.registry import (  # noqa: F401
    BOUNDARY_LAYER, CONVENTIONAL, DISSERTATION, MODEL_BASED, Controller, ControllerError,
    DesignInputs, build_checked, color, controller_names,
    controllers, discover, get_controller, label, register, unregister)

discover()
