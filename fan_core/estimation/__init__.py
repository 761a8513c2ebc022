"""World-frame state estimation of the followed target (Kalman filter, measurement model)."""
