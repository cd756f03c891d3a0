"""Landmark classifier: the paper's shallow CNN giving p(z_i | O^i) from one camera image."""
from agent.classifier.dataset import NONE_CLASS_NAME, LandmarkDataset, ViewpointConfig, make_dataset
from agent.classifier.inference import LandmarkClassifier, default_model_path
from agent.classifier.model import CnnArchitecture, LandmarkCnn

__all__ = ["CnnArchitecture", "LandmarkClassifier", "LandmarkCnn", "LandmarkDataset", "NONE_CLASS_NAME",
           "ViewpointConfig", "default_model_path", "make_dataset"]
