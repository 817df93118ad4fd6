"""The error hierarchy: every failure a user can cause is a ``RigError`` with a one-line message."""


class RigError(Exception):
    """Base class of every error rigjax raises on purpose."""


class ConfigError(RigError):
    """A configuration file is missing, unreadable or has a wrong value."""


class MeshError(RigError):
    """A mesh file cannot be read or is unusable (empty, non-finite, zero extent...)."""


class SkeletonError(RigError):
    """A skeleton template is invalid (unknown parent, cycle, duplicate name...)."""


class EmbeddingError(RigError):
    """No embedding of the skeleton fits the mesh within the penalty budget."""

    def __init__(self, message: str, joint: str | None = None, best_penalty: float | None = None):
        super().__init__(message)
        self.joint = joint
        self.best_penalty = best_penalty


class RefinementError(RigError):
    """Refinement produced non-finite joints."""


class SkinningError(RigError):
    """Bone-heat weights could not be computed."""


class MotionError(RigError):
    """A motion file cannot be read or does not fit the rig."""
