"""Realism models between the simulator and the follower: what a real drone's follower
meets and a perfect simulation hides (docs/realism.md).

- perception latency and frame dropping in simulated time (`latency`, `source`): the
  command for a frame taken at t is applied at t + latency, and frames that arrive while
  perception is busy are dropped, as `fan_core.io.video.LatestFrameReader` does;
- camera faults (`camera`, `link`): transport latency, lost frames (Gilbert-Elliott),
  Gaussian and shot noise, motion blur, exposure and white-balance drift, JPEG;
- the estimated pose (`estimator`): the follower reads the vehicle's state with an
  estimator's noise, drift and lag, not MuJoCo's truth;
- the `[realism]` scenario section and its profiles (`config`, `profiles`).

`rig.build_rig` composes them around a world's vehicle, frame source and clock; with the
"ideal" profile it returns the plain ones, so runs are exactly those without realism.

This package's __init__ imports nothing: fan_sim.scenario imports the config from here,
and the modules that use the world would make that import circular.
"""
