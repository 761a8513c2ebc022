"""Sweeps: many closed-loop runs over scenario fields, in parallel, into one table.

    spec (spec.py) -> points with stable ids -> executor (executor.py: local processes or
    Ray tasks, each point run by worker.py) -> results table (table.py) -> plots
    (fan_sim.plot); engine.py ties them together, cli.py is `fan sweep / tune / plot`.
"""
