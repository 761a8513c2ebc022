"""Control: the visual servo (P / PID with feedforward), the tilt budget that keeps the
target in view, the catch-up that releases it, and the camera mount."""
