"""Drake systems of the EMRM: controllers, disturbance sources, planners.

Each module holds its numeric core as plain numpy functions beside the `LeafSystem`s that
clock them, so tests can call the cores without a diagram. Nothing is imported here
eagerly: `from emrm_drake.systems.controllers import get_controller`.
"""
