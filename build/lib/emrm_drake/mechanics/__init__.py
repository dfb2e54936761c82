"""Rigid-body mechanics of a spec without Drake: Lie-group operations (`lie`),
product-of-exponentials kinematics (`kinematics`) and Lie-group dynamics (`dynamics`),
each checked against Drake's plant in the tests."""
