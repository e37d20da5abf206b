"""Kinematics of every Universal Robots arm vservo knows: `URModel` (nominal DH, joint position and speed
limits, a TCP offset; fk, jacobian, ik) and the table of published figures (`models.py`)."""

from vservo.servo.kinematics.models import MODEL_NAMES, MODELS, UNSUPPORTED, get_model, model_from_controller
from vservo.servo.kinematics.ur import URModel

__all__ = ["MODELS", "MODEL_NAMES", "UNSUPPORTED", "URModel", "get_model", "model_from_controller"]
