"""vsdata: the data layer of pegvs — component cards, label geometry, crops and the dataset format."""

from vsdata.camera import Camera, look_at
from vsdata.cards import Card, load_card
from vsdata.crop import CropGeometry, crop_geometry, extract_crop
from vsdata.errors import (
    CalibrationError,
    CardError,
    DatasetError,
    InsertionExistsError,
    SchemaError,
    SourceError,
    SplitError,
    VsdataError,
)
from vsdata.labels import (
    error_directions,
    error_from_labels,
    error_from_offsets,
    labels_from_error,
    project_to_plane,
    scalar_errors_from_labels,
)

__all__ = [
    "CalibrationError",
    "Camera",
    "Card",
    "CardError",
    "CropGeometry",
    "DatasetError",
    "InsertionExistsError",
    "SchemaError",
    "SourceError",
    "SplitError",
    "VsdataError",
    "crop_geometry",
    "error_directions",
    "error_from_labels",
    "error_from_offsets",
    "extract_crop",
    "labels_from_error",
    "load_card",
    "look_at",
    "project_to_plane",
    "scalar_errors_from_labels",
]
