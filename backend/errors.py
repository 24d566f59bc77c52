"""Typed errors, one family per concern, each message telling the user what is wrong. Every error the
product raises on purpose is a PepperGraspError and lives here; the modules that raise them import them."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:  # errors sit below every layer: the planner's records are named for type checkers only
    from backend.planner.records import FailureCause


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


class RobotTippedError(RobotError):
    """The robot tipped over (its centre of mass left the wheels' support): nothing moves until a person
    has stood it up and the robot is started again."""


class RobotTimeoutError(RobotError):
    """The robot did not answer or finish in time."""


class RobotReplyError(RobotError):
    """The robot answered with something malformed (e.g. an image buffer of the wrong length)."""


class ScenarioError(PepperGraspError, ValueError):
    """A scenario spec that cannot produce a world; the message names the field."""


# -- perception ------------------------------------------------------------------------------------------


class InvalidImageError(PepperGraspError, ValueError):
    """An image a detector cannot take: not an (H, W, 3) uint8 array of a usable size."""


class DetectorConfigError(PepperGraspError, ValueError):
    """A detector set up with a model, label map or label filter that do not fit together."""


class TextReaderError(PepperGraspError):
    """The text reader could not be built (its package or model files missing) or could not read an image."""


class DepthError(PepperGraspError):
    """No depth for this detection: the geometry cannot support one (the message says why)."""


class DepthCloudError(PepperGraspError, ValueError):
    """A depth map that does not fit its frame, or an unusable sampling."""


class MapError(PepperGraspError, ValueError):
    """A look, surface, obstacle or correction the world map cannot take: not finite, or of the wrong shape."""


class EdgeNotFound(PepperGraspError):
    """No surface edge in the frame (the message says why)."""


class CalibrationError(PepperGraspError):
    """A calibration dataset or fit that cannot give a calibration (the message says what to fix)."""


# -- the grasp planner -----------------------------------------------------------------------------------


class SessionStateError(PepperGraspError, RuntimeError):
    """An operator action that does not fit the session's state (the message says why)."""


class PhaseFailure(PepperGraspError):
    """A phase ended without its outcome; `cause` is the session's failure cause."""

    def __init__(self, cause: FailureCause, message: str) -> None:
        super().__init__(message)
        self.cause = cause
        self.message = message


class TargetRejected(PepperGraspError, ValueError):
    """An operator's target the planner cannot use (the message says why)."""


class ObjectCutOff(TargetRejected):
    """The clicked object's box ends at the image border: look lower and try again."""


# -- the session store -----------------------------------------------------------------------------------


class SessionStoreError(PepperGraspError):
    """The session store cannot be opened or used as asked; the message names its file."""


class SessionNotFoundError(PepperGraspError, KeyError):
    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class PhaseNotFoundError(SessionStoreError, KeyError):
    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


# -- the operator's app ----------------------------------------------------------------------------------


class AppCommandError(PepperGraspError, RuntimeError):
    """An operator command the runtime cannot carry out now (the message says why)."""


class NotFoundError(PepperGraspError):
    """No such session, frame or report (the message says which)."""


class InvalidRequestError(PepperGraspError, ValueError):
    """A request the models accept that still cannot be carried out as asked (the message says why)."""


class NotReadyError(PepperGraspError):
    """Asked for something the app does not have yet (no camera frame yet, say)."""


class AuthError(PepperGraspError):
    """Not logged in, or a wrong token."""


class ControlError(PepperGraspError):
    """Logged in, but another operator controls the robot (the message says who)."""


class NameTakenError(PepperGraspError):
    """Another logged-in operator already goes by this name, or by one that looks the same."""


class MixedScriptNameError(PepperGraspError, ValueError):
    """A name that mixes scripts (Latin and Cyrillic letters, say): it could pass for someone else's."""


class LoginThrottledError(PepperGraspError):
    """Too many wrong tokens from one client lately: no login from it is tried for `retry_after_s`."""

    def __init__(self, message: str, retry_after_s: float) -> None:
        super().__init__(message)
        self.retry_after_s = retry_after_s


class WeakTokenError(PepperGraspError, ValueError):
    """A control token set by hand that is too easy to guess: refused at start, the message says how to make one."""


class PasswordSourceError(PepperGraspError):
    """The password file is missing, unreadable, too open or empty."""


class ViewerGateError(PepperGraspError):
    """viser's websocket server cannot be gated (another viser version): the 3D view does not start."""


class ViewerCommandError(PepperGraspError):
    """A command from the 3D view that cannot be carried out now (the message says why)."""


class BusCommandError(PepperGraspError):
    """A command rejected before it reaches the runtime; carries its status."""

    def __init__(self, status: int, detail: str) -> None:
        super().__init__(detail)
        self.status = status


class BusConfigError(PepperGraspError, ValueError):
    """Settings that would leave the bus open: refused at start, the message naming the setting to change."""


# -- model weights ---------------------------------------------------------------------------------------


class ModelError(PepperGraspError):
    """A model that cannot be found, fetched or trusted."""


class UnknownModelError(ModelError, KeyError):
    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class ModelFetchError(ModelError):
    """The weights could not be downloaded or unpacked."""


class ModelHashError(ModelError):
    """The downloaded bytes are not the ones the manifest names."""


# -- the virtual Pepper ----------------------------------------------------------------------------------


class NaoqiCallError(PepperGraspError, RuntimeError):
    """Raised inside a service method; the client receives its message."""
