"""Grasp rectangles, the IoU metric, label maps, augmentation, and dataset readers/writers."""

from gg.data.augment import Augmented, augment, augment_batch
from gg.data.convert import convert_cornell, convert_jacquard, crop_cornell, fill_holes, resize_depth
from gg.data.cornell import (CornellSample, fit_camera, iter_cornell, read_cornell_sample, read_cpos,
                             read_depth_tiff, read_pcd)
from gg.data.h5 import Dataset, DatasetWriter, export_jacquard, read_dataset, write_dataset
from gg.data.jacquard import (JacquardSample, iter_jacquard, read_jacquard_grasps, read_jacquard_sample,
                              write_jacquard_grasps)
from gg.data.labels import MAX_WIDTH_PX, label_maps, make_training_batch, net_input
from gg.data.metrics import angle_diff, grasp_match, grasp_match_batch, iou, iou_raster
from gg.data.rect import (Rect, compact_corners, corners_to_rect, grasps_to_corners, polygon_mask,
                          rect_to_corners, wrap_angle)

__all__ = [
    "MAX_WIDTH_PX", "Augmented", "CornellSample", "Dataset", "DatasetWriter", "JacquardSample", "Rect",
    "angle_diff", "augment", "augment_batch", "compact_corners", "convert_cornell", "convert_jacquard",
    "corners_to_rect", "crop_cornell", "export_jacquard", "fill_holes", "fit_camera", "grasp_match",
    "grasp_match_batch", "grasps_to_corners", "iou", "iou_raster", "iter_cornell", "iter_jacquard",
    "label_maps", "make_training_batch", "net_input", "polygon_mask", "read_cornell_sample", "read_cpos",
    "read_dataset", "read_depth_tiff", "read_jacquard_grasps", "read_jacquard_sample", "read_pcd",
    "rect_to_corners", "resize_depth", "wrap_angle", "write_dataset", "write_jacquard_grasps",
]
