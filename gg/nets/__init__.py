"""The GG-CNN family: architectures as values, pure init/apply, weight import."""

from gg.nets.arch import (ARCHS, BIG, GGCNN, GGCNN2, GGCNN_PLUS, NARROW, SHALLOW, Arch, Layer, apply,
                          check_params, count_params, get_arch, init)
from gg.nets.keras_import import load_keras
from gg.nets import ensemble, scale
from gg.nets.pretrained import InferenceSettings, inference_settings, load_pretrained
from gg.types import GraspMaps

__all__ = ["ARCHS", "BIG", "GGCNN", "GGCNN2", "GGCNN_PLUS", "NARROW", "SHALLOW", "Arch", "GraspMaps",
           "InferenceSettings", "Layer", "apply", "check_params", "count_params", "ensemble", "get_arch",
           "inference_settings",
           "init", "load_keras", "load_pretrained", "scale"]
