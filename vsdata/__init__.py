"""vsdata: the data layer of pegvs — cards, label geometry, crops and the dataset format."""

from vsdata._camera_fit import CameraFit, check_camera_fit, fit_cameras, fit_card_cameras
from vsdata._info import FORMAT_NAME, FORMAT_VERSION, DatasetInfo
from vsdata._loader import SampleIndex
from vsdata._pose_info import PoseInfo
from vsdata._pose_store import PoseDataset, PoseDatasetWriter
from vsdata._reader import Dataset, Insertion
from vsdata._store import write_atomic
from vsdata._verify import verify_dataset
from vsdata._writer import DatasetWriter
from vsdata.camera import Camera, look_at
from vsdata.cards import Card, load_card
from vsdata.crop import CropGeometry, crop_geometry, extract_crop
from vsdata.errors import (
    CalibrationError,
    CardError,
    DatasetError,
    IncompleteBuildError,
    InsertionExistsError,
    PerturbError,
    PoseError,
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
from vsdata.perturb import Perturber, PerturbSettings, load_photos, parse_perturb
from vsdata.splits import split_by_ids, split_by_insertion

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "CalibrationError",
    "Camera",
    "CameraFit",
    "Card",
    "CardError",
    "CropGeometry",
    "Dataset",
    "DatasetError",
    "DatasetInfo",
    "DatasetWriter",
    "IncompleteBuildError",
    "Insertion",
    "InsertionExistsError",
    "PerturbError",
    "PerturbSettings",
    "Perturber",
    "PoseDataset",
    "PoseDatasetWriter",
    "PoseError",
    "PoseInfo",
    "SampleIndex",
    "SchemaError",
    "SourceError",
    "SplitError",
    "VsdataError",
    "check_camera_fit",
    "crop_geometry",
    "error_directions",
    "error_from_labels",
    "error_from_offsets",
    "extract_crop",
    "fit_cameras",
    "fit_card_cameras",
    "labels_from_error",
    "load_card",
    "load_photos",
    "look_at",
    "parse_perturb",
    "project_to_plane",
    "scalar_errors_from_labels",
    "split_by_ids",
    "split_by_insertion",
    "verify_dataset",
    "write_atomic",
]
