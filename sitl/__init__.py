"""MuJoCo as PX4's simulator (simulator_mavlink, lockstep) and a PX4 SITL launcher.

Entry point for a run: `sitl.session.Px4Session` (see its docstring and docs/px4.md).
"""
