"""Errors of the perception backends, importable without torch (the CLI catches them)."""


class BackendError(RuntimeError):
    """An open-set backend cannot be built: bad device, dtype, option or checkpoint."""


class CheckpointError(BackendError):
    """A checkpoint is missing, incomplete, corrupt, unsafe or of the wrong model type."""
