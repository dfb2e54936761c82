"""The committed model files (SDF) and scenarios, shipped with the package as
`emrm_drake.models` (found through importlib.resources, so any install finds them)."""
