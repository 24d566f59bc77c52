"""Typed errors, one family per concern, each message telling the user what is wrong."""


class PepperGraspError(Exception):
    """Base of every error this package raises on purpose."""


class KinematicsError(PepperGraspError, ValueError):
    """A kinematics request that cannot be served as asked."""


class UnknownFrameError(KinematicsError, KeyError):
    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class UnknownJointError(KinematicsError, KeyError):
    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


class InvalidTargetError(KinematicsError):
    """A target that is NaN, infinite or malformed."""


class InvalidJointSetError(KinematicsError):
    """A joint set that is empty or names joints that cannot be used."""


class JointLimitError(KinematicsError):
    """A configuration outside the joint limits."""


class GeometryError(PepperGraspError, ValueError):
    """A camera or transform computation with no meaningful answer."""


class InvalidPixelError(GeometryError):
    """A pixel or depth that is NaN, infinite or out of range."""


class PointBehindCameraError(GeometryError):
    """A point that projects from behind the image plane."""


class RobotError(PepperGraspError):
    """A robot adapter could not do what was asked."""


class RobotConnectionError(RobotError):
    """The link to the robot is missing or was lost; reconnect explicitly."""


class RobotCommandError(RobotError, ValueError):
    """A command with a NaN, an unknown joint or camera, or another value the robot cannot take."""


class RobotStoppedError(RobotError):
    """Motion was requested while the robot is stopped; call resume() first."""


class RobotAsleepError(RobotError):
    """Motion was requested while the motors are off; call wake_up() first."""


class RobotTimeoutError(RobotError):
    """The robot did not answer or finish in time."""


class RobotReplyError(RobotError):
    """The robot answered with something malformed (e.g. an image buffer of the wrong length)."""


class ScenarioError(PepperGraspError, ValueError):
    """A scenario spec that cannot produce a world; the message names the field."""
