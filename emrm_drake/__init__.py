"""emrm_drake: the modular extendable redundant manipulator of H. Yi (2012), in Drake."""

from emrm_drake.arm.spec import ArmSpec, EndEffectorSpec, ModuleSpec, SerpentineSpec

__all__ = ["ArmSpec", "EndEffectorSpec", "ModuleSpec", "SerpentineSpec"]
__version__ = "0.1.0"
