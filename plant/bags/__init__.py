"""ROS bags of the insertion cell: record plant runs, build datasets from logged bags, replay them.

The topic layout and frame ids are in :mod:`plant.bags._topics` and
``plant/bags/TOPICS.md``; the events in :mod:`plant.bags._events`.
"""

from plant.bags._events import EVENT_KINDS, Event
from plant.bags._topics import CameraTopics, TopicMap, load_topic_map, parse_topic_map
from plant.bags.reader import (
    BagLog,
    CameraStream,
    LoggedInsertion,
    LoggedSample,
    iter_sample_images,
    open_bag,
    read_bag,
)
from plant.bags.source import BagSource, build_dataset
from plant.bags.writer import BAG_FORMATS, BagWriter

__all__ = [
    "BAG_FORMATS",
    "EVENT_KINDS",
    "BagLog",
    "BagSource",
    "BagWriter",
    "CameraStream",
    "CameraTopics",
    "Event",
    "LoggedInsertion",
    "LoggedSample",
    "TopicMap",
    "build_dataset",
    "iter_sample_images",
    "load_topic_map",
    "open_bag",
    "parse_topic_map",
    "read_bag",
]
