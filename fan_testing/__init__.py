"""Helpers for the tests and the benchmarks, outside the flight package (fan_core).

- `fan_testing.synthetic`: synthetic top-down scenes with exact masks (no simulator);
- `fan_testing.random_checkpoints`: DINO / CLIP / SAM checkpoints with random weights,
  written as `save_pretrained` writes real ones;
- `fan_testing.models`: checks that every configuration field is strict and bounded;
- `fan_testing.strategies`: Hypothesis strategies (unit quaternions);
- `fan_testing.live`: the live follower against `fan sim` (its scenario, its process).

Nothing in fan_core, fan_sim or sitl imports this package.
"""
